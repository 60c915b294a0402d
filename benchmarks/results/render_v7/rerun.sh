#!/bin/bash
# Renderer version 7's reruns with the bundled model (README.md here):
#   benchmarks/results/render_v7/rerun.sh
# 1. every synthetic benchmark (benchmarks/rerun_synthetic.sh) with four held-out seed pairs;
# 2. pedestrian AP50 on twelve `hard` seed sets (3 x 80 frames each), per set: how often a set
#    meets issue 10's 0.95, which one set alone cannot say (version 6's cells: seeds_v6/, the
#    same command on commit 03e1b08).
set -e
cd "$(dirname "$0")/../../.."
OUT=benchmarks/results/render_v7; N=models/amot-synth-s-int8.onnx; L=runs/v7
mkdir -p "$OUT/seeds" "$L"
HELDOUT_PAIRS="2100:3100 2200:3200 2300:3300 2400:3400" benchmarks/rerun_synthetic.sh "$OUT" "$N" "$L"
for s in 3000 4000 5000 6000 7000 8000 9000 10000 11000 12000 13000 14000; do
  python benchmarks/detection_ap.py --model "$N" --preset hard --num-seqs 3 --frames 80 --seed $s \
      --out "$OUT/seeds/det_hard$s" > /dev/null
done
echo "seeds $(date +%T)"
python benchmarks/results/render_v7/seed_table.py "$OUT/seeds" "$OUT/seeds_v6" > "$OUT/seeds/table.md"   # README.md quotes it
