"""Name the twelve stages in amot.source of runs/b28/M/ (stage 12, README.md here) and write the
files to models/, whose amot.source until now names stage 11. Run from the repository root, after:

    python -m export.make_default --checkpoint runs/c28/best.pt --out-dir runs/b28
    python -m export.static_resize runs/b28/amot-synth-s.onnx runs/b28/B/amot-synth-s.onnx --input 736x416
    python -m export.quantize runs/b28/B/amot-synth-s.onnx runs/b28/B/amot-synth-s-int8.onnx
    python -m export.calibrate_hm --model runs/b28/B/amot-synth-s-int8.onnx --also runs/b28/B/amot-synth-s.onnx \
        --out-dir runs/b28/M
"""
import onnx

from export.onnx_export import save_atomic, set_metadata

OLD = onnx.load("models/amot-synth-s.onnx")
old = {p.key: p.value for p in OLD.metadata_props}["amot.source"].split("; hm logit offsets")[0]
assert old.count("eleven stages (") == 1 and old.endswith("stage 11 trains stage 10 longer at lr 2e-4)"), old
base = (old.replace("eleven stages (", "twelve stages (").replace("1600 steps)", "1600 + 1500 steps)")
        [:-1] + "; stage 12 fine-tunes stage 11 as bundled, its hm offsets included, on renderer version 7 "
        "(pedestrians and vehicles heed each other) with the pedestrian heatmap loss x2 at lr 1.5e-4)")
for name in ("amot-synth-s.onnx", "amot-synth-s-int8.onnx"):
    m = onnx.load(f"runs/b28/M/{name}")
    src = {p.key: p.value for p in m.metadata_props}["amot.source"]
    head, rest = src.split("; ", 1)
    assert head.startswith("amot-synth-s: JDESmall (1578334 params) fine-tuned from models/amot-synth-s.onnx"), head
    assert head.endswith("step 1500"), head
    set_metadata(m, {"amot.source": f"{base}; {rest}"})
    save_atomic(m, f"models/{name}")
    print(name, "::", f"{base}; {rest}"[-900:])
