#!/bin/bash
# evaluate runs/c25/best.pt (stage 11 fine-tuned on version 3's labels) with its own class offsets,
# on version 3's ground truth; the bundled file's numbers on the same sets: ../visibility_v3/.
set -e
source /work/venv/bin/activate
cd /work/main
N=runs/new25; E=benchmarks/results/trial_stage12_vis3; CK=${1:-runs/c25/best.pt}
python -m export.make_default --checkpoint $CK --out-dir $N --calibrate-hm 2>&1 | grep -v WARN | tail -4
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:11000:3:80 uav:12000:10:40 uav:20000:20:30 uav:1000:10:60; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s --out $E/det_$p$s > /dev/null
  echo "== $spec $(date +%T)"; grep -E "^\| amot-synth-s-int8.onnx \|" $E/det_$p$s.md | head -1
done
