#!/bin/bash
# Stage 13 bundled (../trial_stage13_hard/, README there): every synthetic benchmark rerun with
# it, on renderer version 7, as ../stage12/rerun.sh did for stage 12 (whose numbers stay in
# ../stage12/):
#   benchmarks/results/stage13/rerun.sh
# 1. benchmarks/rerun_synthetic.sh with the four held-out seed pairs (run_all.py rewrites
#    benchmarks/results/*.md and results/heldout_seeds/);
# 2. the network latency, interleaved: stage 8 (the graph of issue 10's day, commit f5994dc),
#    stage 12 (bundled until now, commit fc5d5a1) and stage 13;
# 3. AP50 on the twelve `hard` seed sets against stage 12's (../stage12/seeds/). (As run, steps 1
#    and 3 spelled out detection_sets.sh's two loops; the same commands.)
set -e
cd "$(dirname "$0")/../../.."
source /work/venv/bin/activate
OUT=benchmarks/results/stage13; N=models/amot-synth-s-int8.onnx; L=runs/s13
mkdir -p "$OUT/seeds" "$L"
HELDOUT_PAIRS="2100:3100 2200:3200 2300:3300 2400:3400" benchmarks/rerun_synthetic.sh "$OUT" "$N" "$L"
git show f5994dc:models/amot-synth-s-int8.onnx > "$L/stage8-int8.onnx"
git show fc5d5a1:models/amot-synth-s-int8.onnx > "$L/stage12-int8.onnx"
python benchmarks/net_latency.py "$L/stage8-int8.onnx" "$L/stage12-int8.onnx" "$N" --frames 200 --out "$OUT/net_latency" | tail -4
echo "latency $(date +%T)"
PARTS=seeds benchmarks/detection_sets.sh "$N" "$OUT" benchmarks/results/stage12/seeds
