#!/bin/bash
# evaluate runs/c23/best.pt against stage 10 (runs/stage10-models); outputs in runs/eval23/
set -e
source /work/venv/bin/activate
cd /work/main
O=runs/stage10-models; N=runs/new23; E=runs/eval23; CK=${1:-runs/c23/best.pt}
mkdir -p $E
python -m export.make_default --checkpoint $CK --out-dir $N 2>&1 | grep -v WARN
python benchmarks/net_latency.py runs/stage8-models/amot-synth-s-int8.onnx $O/amot-synth-s-int8.onnx $N/amot-synth-s-int8.onnx --frames 100 --threads 2 --out $E/net_latency.json | tail -3
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40 uav:1000:10:60; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $O/amot-synth-s-int8.onnx --model $N/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s --out $E/det_$p$s.json > /dev/null
  echo "== $spec"; grep -E "^\|" $E/det_$p$s.md | head -4
done
python benchmarks/reid.py $O/amot-synth-s-int8.onnx $N/amot-synth-s-int8.onnx --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 --split uav:11000:3 --num-seqs 10 --frames 80 --out $E/reid.json | tail -14
