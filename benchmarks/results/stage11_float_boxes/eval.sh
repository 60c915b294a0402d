#!/bin/bash
# The bundled amot-synth-s since 2026-12-24 (stage 11, box heads float in int8) against the file
# bundled before it (stage 10 with offsets, commit 40c1298, int8 box heads), then every benchmark.
set -e
source /work/venv/bin/activate
cd /work/main
R=benchmarks/results; D=$R/stage11_float_boxes; O=runs/whf/old   # O: git show 40c1298:models/amot-synth-s{,-int8}.onnx
N=models/amot-synth-s-int8.onnx
python benchmarks/net_latency.py runs/stage8-models/amot-synth-s-int8.onnx $O/amot-synth-s-int8.onnx $N --frames 100 --threads 2 --out $D/net_latency.json | tail -3
for spec in uav:1000:10:60 hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $O/amot-synth-s-int8.onnx --model $N --preset $p --num-seqs $n --frames $f --seed $s --out $D/det_$p$s > /dev/null
  echo "det $spec $(date +%T)"
done
python benchmarks/reid.py $O/amot-synth-s-int8.onnx $N --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 --split uav:11000:3 --num-seqs 10 --frames 80 --out $D/reid.json | tail -3
echo "reid $(date +%T)"
python benchmarks/run_all.py --peers-python /tmp/peers-venv/bin/python > runs/ra-final.log 2>&1; echo "run_all rc=$? $(date +%T)"
for pair in 2100:3100 2200:3200; do
  IFS=: read u h <<< "$pair"
  python benchmarks/run_all.py --skip-speed --split-seeds uav=$u,hard=$h --out $R/heldout_seeds/uav${u}_hard$h \
      --peers-dir runs/ra-seeds-$u/peers --peers-python /tmp/peers-venv/bin/python > runs/ra-seeds-$u.log 2>&1
  echo "heldout $pair rc=$? $(date +%T)"
done
