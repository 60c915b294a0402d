#!/bin/bash
# evaluate runs/c29/best.pt (train.sh) with its own class offsets: int8 AP50 on the seven held-out
# sets and the twelve `hard` seed sets, against the bundled stage 12 (../stage12/).
set -e
source /work/venv/bin/activate
cd /work/main
N=runs/new29; E=benchmarks/results/trial_stage13_hard; CK=${1:-runs/c29/best.pt}
python -m export.make_default --checkpoint "$CK" --out-dir $N --calibrate-hm 2>&1 | grep -v WARN | tail -4
benchmarks/detection_sets.sh $N/amot-synth-s-int8.onnx $E benchmarks/results/stage12/seeds
cat $E/seeds/table.md
