#!/bin/bash
# evaluate runs/c24/best.pt (stage 11 trained longer) with its own class offsets; outputs in runs/eval24/.
# The bundled file's numbers on the same sets come from the same script version:
# benchmarks/results/ap_by_size_and_blur/ (six sets) and stage11_float_boxes/ (uav 1000, reid).
set -e
source /work/venv/bin/activate
cd /work/main
N=runs/new24; E=runs/eval24; CK=${1:-runs/c24/best.pt}
mkdir -p $E
python -m export.make_default --checkpoint $CK --out-dir $N --calibrate-hm 2>&1 | grep -v WARN | tail -4
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40 uav:1000:10:60; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s --out $E/det_$p$s > /dev/null
  echo "== $spec $(date +%T)"; grep -E "^\| amot-synth-s-int8.onnx \|" $E/det_$p$s.md | head -1
done
python benchmarks/reid.py $N/amot-synth-s-int8.onnx --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 --split uav:11000:3 --num-seqs 10 --frames 80 --out $E/reid.json | tail -8
echo "reid $(date +%T)"
python benchmarks/run_all.py --model $N/amot-synth-s-int8.onnx --skip-speed --out runs/ra-new24/results --peers-dir runs/ra-new24/peers \
    --peers-python /tmp/peers-venv/bin/python > runs/ra-new24.log 2>&1; echo "run_all rc=$? $(date +%T)"
