#!/bin/bash
# Renderer version 3 (2026-12-24): the ground truth's visibility counts the objects drawn over an
# object. The pixels are those of version 2, so the bundled model (stage 11) is unchanged; every
# benchmark that reads the synthetic ground truth is rerun with it. Speed and network latency do
# not read it and are not rerun.
set -e
source /work/venv/bin/activate
cd /work/main
R=benchmarks/results; D=$R/visibility_v3
N=models/amot-synth-s-int8.onnx
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:1000:10:60 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N --preset $p --num-seqs $n --frames $f --seed $s --out $D/det_$p$s > /dev/null
  echo "det $spec $(date +%T)"
done
python benchmarks/reid.py $N --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 --split uav:11000:3 \
    --num-seqs 10 --frames 80 --out $D/reid.json | tail -3
echo "reid $(date +%T)"
python benchmarks/run_all.py --skip-speed --peers-python /tmp/peers-venv/bin/python > runs/vis3/ra.log 2>&1
echo "run_all rc=$? $(date +%T)"
for pair in 2100:3100 2200:3200; do
  IFS=: read u h <<< "$pair"
  python benchmarks/run_all.py --skip-speed --split-seeds uav=$u,hard=$h --out $R/heldout_seeds/uav${u}_hard$h \
      --peers-dir runs/vis3/peers-$u --peers-python /tmp/peers-venv/bin/python > runs/vis3/ra-seeds-$u.log 2>&1
  echo "heldout $pair rc=$? $(date +%T)"
done
