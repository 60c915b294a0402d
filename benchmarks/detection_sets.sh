#!/bin/bash
# int8 AP50 of one contract model on the detection sets issue 10's targets are read on: the seven
# held-out sets and the twelve `hard` seed sets of 3 x 80 frames, with the seed table against
# another model's seed folder:
#   benchmarks/detection_sets.sh MODEL OUT [BASE_SEEDS]
# writes OUT/det_<preset><seed>.md|json, OUT/seeds/det_hard<seed>.md|json and OUT/seeds/table.md
# (cells MODEL / BASE_SEEDS' model; default base: benchmarks/results/stage12/seeds). PARTS picks
# what runs (default "held-out seeds"; benchmarks/rerun_synthetic.sh runs the held-out part).
set -e
N=${1:?usage: detection_sets.sh MODEL OUT [BASE_SEEDS]}; OUT=${2:?usage: detection_sets.sh MODEL OUT [BASE_SEEDS]}
BASE=${3:-benchmarks/results/stage12/seeds}; PARTS=${PARTS:-held-out seeds}
mkdir -p "$OUT"
if [[ " $PARTS " == *" held-out "* ]]; then
  for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:1000:10:60 uav:20000:20:30 uav:11000:3:80 uav:12000:10:40; do
    IFS=: read -r p s n f <<< "$spec"
    python benchmarks/detection_ap.py --model "$N" --preset "$p" --num-seqs "$n" --frames "$f" --seed "$s" \
        --out "$OUT/det_$p$s" > /dev/null
    echo "det $spec $(date +%T)"
  done
fi
if [[ " $PARTS " == *" seeds "* ]]; then
  mkdir -p "$OUT/seeds"
  for s in 3000 4000 5000 6000 7000 8000 9000 10000 11000 12000 13000 14000; do
    python benchmarks/detection_ap.py --model "$N" --preset hard --num-seqs 3 --frames 80 --seed $s \
        --out "$OUT/seeds/det_hard$s" > /dev/null
  done
  echo "seeds $(date +%T)"
  python benchmarks/results/render_v7/seed_table.py "$OUT/seeds" "$BASE" > "$OUT/seeds/table.md"
fi
