"""Name the eleven stages in amot.source of B/ (stage 11, see README.md) and write the files to models/;
old/ holds the files bundled before (git show 40c1298:models/amot-synth-s.onnx). Run from the repository root."""
import onnx
from export.onnx_export import save_atomic, set_metadata

OLD_BASE = onnx.load("old/amot-synth-s.onnx")
old = {p.key: p.value for p in OLD_BASE.metadata_props}["amot.source"].split("; hm logit offsets")[0]
assert old.count("ten stages (") == 1 and old.endswith("stage 10 a stride-2 skip into the stride-4 neck)")
base = (old.replace("ten stages (", "eleven stages (").replace("2334 steps)", "2334 + 1600 steps)")
        .replace("stages 3-10", "stages 3-11").replace("stages 4-10", "stages 4-11").replace("stages 6-10", "stages 6-11")
        .replace("stages 7-10", "stages 7-11").replace("stages 8-10", "stages 8-11")
        [:-1] + "; stage 11 trains stage 10 longer at lr 2e-4)")
for name in ("amot-synth-s.onnx", "amot-synth-s-int8.onnx"):
    m = onnx.load(f"B/{name}")
    src = {p.key: p.value for p in m.metadata_props}["amot.source"]
    head, rest = src.split("; ", 1)
    assert head.startswith("amot-synth-s: JDESmall (1578334 params) fine-tuned from runs/stage10-models"), head
    set_metadata(m, {"amot.source": f"{base}; {rest}"})
    save_atomic(m, f"models/{name}")
    print(name, "::", f"{base}; {rest}"[-700:])
