#!/bin/bash
# Renderer version 4 (2026-12-24): vehicles no longer drive through each other (amot_cli/synth/
# traffic.py). The pixels change, the bundled model (stage 11) does not; every benchmark that
# reads the synthetic scenes is rerun with it, as visibility_v3/eval.sh did for version 3.
set -e
source /work/venv/bin/activate
cd /work/main
R=benchmarks/results; D=$R/traffic_v4
N=models/amot-synth-s-int8.onnx
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:1000:10:60 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N --preset $p --num-seqs $n --frames $f --seed $s --out $D/det_$p$s > /dev/null
  echo "det $spec $(date +%T)"
done
python benchmarks/reid.py $N --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 --split uav:11000:3 \
    --num-seqs 10 --frames 80 --out $D/reid.json | tail -3
echo "reid $(date +%T)"
python benchmarks/results/traffic_v4/traffic_stats.py > $D/traffic_stats_v4.md
python benchmarks/run_all.py --skip-speed --peers-python /tmp/peers-venv/bin/python > runs/v4/ra.log 2>&1
echo "run_all rc=$? $(date +%T)"
for pair in 2100:3100 2200:3200; do
  IFS=: read u h <<< "$pair"
  python benchmarks/run_all.py --skip-speed --split-seeds uav=$u,hard=$h --out $R/heldout_seeds/uav${u}_hard$h \
      --peers-dir runs/v4/peers-$u --peers-python /tmp/peers-venv/bin/python > runs/v4/ra-seeds-$u.log 2>&1
  echo "heldout $pair rc=$? $(date +%T)"
done
