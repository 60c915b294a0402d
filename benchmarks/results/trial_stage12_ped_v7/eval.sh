#!/bin/bash
# evaluate runs/c28/best.pt (train.sh) with its own class offsets on renderer version 7's seven
# held-out sets and the twelve `hard` seed sets; the bundled file's numbers on the same scenes,
# from the same commands: ../render_v7/det_*.md and ../render_v7/seeds/.
set -e
source /work/venv/bin/activate
cd /work/main
N=runs/new28; E=benchmarks/results/trial_stage12_ped_v7; CK=${1:-runs/c28/best.pt}
mkdir -p $E/seeds
python -m export.make_default --checkpoint $CK --out-dir $N --calibrate-hm 2>&1 | grep -v WARN | tail -4
for spec in hard:8000:3:80 hard:3000:10:40 hard:12000:10:40 uav:11000:3:80 uav:12000:10:40 uav:20000:20:30 uav:1000:10:60; do
  IFS=: read -r p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model $N/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s \
      --out $E/det_$p$s > /dev/null
  echo "== $spec $(date +%T)"; grep -E "^\| amot-synth-s-int8.onnx \|" $E/det_$p$s.md | head -1
done
for s in 3000 4000 5000 6000 7000 8000 9000 10000 11000 12000 13000 14000; do
  python benchmarks/detection_ap.py --model $N/amot-synth-s-int8.onnx --preset hard --num-seqs 3 --frames 80 --seed $s \
      --out $E/seeds/det_hard$s > /dev/null
done
echo "seeds $(date +%T)"
python benchmarks/results/render_v7/seed_table.py $E/seeds benchmarks/results/render_v7/seeds > $E/seeds/table.md
cat $E/seeds/table.md
