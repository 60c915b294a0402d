#!/bin/bash
# evaluate runs/c27/best.pt (train.sh) with its own class offsets on renderer version 6's seven
# held-out sets and `hard` 6000; the bundled file's numbers on the same scenes: ../render_v6/.
set -e
source /work/venv/bin/activate
cd /work/main
N=runs/new27; E=benchmarks/results/trial_stage12_ped_v6; CK=${1:-runs/c27/best.pt}
python -m export.make_default --checkpoint $CK --out-dir $N --calibrate-hm 2>&1 | grep -v WARN | tail -4
for spec in hard:8000:3:80 hard:6000:3:80 hard:3000:10:40 hard:12000:10:40 uav:11000:3:80 uav:12000:10:40 uav:20000:20:30 uav:1000:10:60; do
  IFS=: read -r p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s \
      --out $E/det_$p$s > /dev/null
  echo "== $spec $(date +%T)"; grep -E "^\| amot-synth-s-int8.onnx \|" $E/det_$p$s.md | head -1
done
python benchmarks/results/camera_v5/ped_misses.py --model $N/amot-synth-s-int8.onnx hard:8000:3:80 hard:6000:3:80 > $E/ped_misses.md
