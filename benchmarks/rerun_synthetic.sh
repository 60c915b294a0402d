#!/bin/bash
# Rerun every benchmark that reads the synthetic scenes, after a renderer change, with one model:
#   benchmarks/rerun_synthetic.sh OUT [MODEL] [RUNS]
# OUT gets the detection AP of the seven held-out sets (det_*.md/json), the ReID table
# (reid.md/json), the traffic statistics and where hard's small pedestrians are missed
# (ped_misses.md); run_all.py writes benchmarks/results/*.md and
# RESULTS-level tables as always, the two held-out seed pairs go to results/heldout_seeds/;
# logs and the peers' exported detections go to RUNS (default runs/rerun); HELDOUT_PAIRS
# (default "2100:3100 2200:3200") names the held-out uav:hard seed pairs. Tracking first: it is
# what the renderer change is most likely to move.
set -e
OUT=${1:?usage: rerun_synthetic.sh OUT [MODEL] [RUNS]}; N=${2:-models/amot-synth-s-int8.onnx}; L=${3:-runs/rerun}
PEERS=${PEERS_PYTHON:-/tmp/peers-venv/bin/python}
R=benchmarks/results
mkdir -p "$OUT" "$L"
python benchmarks/run_all.py --skip-speed --peers-python "$PEERS" > "$L/ra.log" 2>&1
echo "run_all $(date +%T)"
for pair in ${HELDOUT_PAIRS:-2100:3100 2200:3200}; do
  IFS=: read -r u h <<< "$pair"
  python benchmarks/run_all.py --skip-speed --split-seeds "uav=$u,hard=$h" --out "$R/heldout_seeds/uav${u}_hard$h" \
      --peers-dir "$L/peers-$u" --peers-python "$PEERS" > "$L/ra-seeds-$u.log" 2>&1
  echo "heldout $pair $(date +%T)"
done
PARTS=held-out benchmarks/detection_sets.sh "$N" "$OUT"
python benchmarks/reid.py "$N" --split uav:2000 --split hard:3000 --split uav:7000:3 --split hard:8000:3 \
    --split uav:11000:3 --num-seqs 10 --frames 80 --out "$OUT/reid.json" | tail -3
echo "reid $(date +%T)"
python benchmarks/results/traffic_v4/traffic_stats.py > "$OUT/traffic_stats.md"
python benchmarks/results/camera_v5/ped_misses.py --model "$N" > "$OUT/ped_misses.md"
python benchmarks/results/heldout_seeds/idf1_bound.py > "$R/heldout_seeds/idf1_bound.md"
echo "done $(date +%T)"
