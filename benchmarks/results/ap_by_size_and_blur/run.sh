source /work/venv/bin/activate; cd /work/main
for spec in hard:3000:10:40 hard:8000:3:80 hard:12000:10:40 uav:11000:3:80 uav:20000:20:30 uav:12000:10:40; do
  IFS=: read p s n f <<< "$spec"
  python benchmarks/detection_ap.py --model models/amot-synth-s-int8.onnx --preset $p --num-seqs $n --frames $f --seed $s --out benchmarks/results/ap_by_size_and_blur/det_$p$s > /dev/null
  echo "== $spec"; grep -E "^\| amot|^\| model|^\| distinct" benchmarks/results/ap_by_size_and_blur/det_$p$s.md | head -9
done
