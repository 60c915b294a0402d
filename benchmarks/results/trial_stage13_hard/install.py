"""Name the thirteen stages in amot.source of runs/new29/ (stage 13, README.md here; written by
eval.sh: ``python -m export.make_default --checkpoint runs/c29/best.pt --out-dir runs/new29
--calibrate-hm``) and write both files to models/, whose amot.source until now names stage 12.
The fp32 file gets constant upsampling scales first (``export.static_resize``; the int8 file has
them from ``export.quantize``), as the bundled fp32 file has had since stage 11.
Run from the repository root."""
import onnx

from export.onnx_export import save_atomic, set_metadata
from export.static_resize import NOTE, make_upsampling_static

OLD = onnx.load("models/amot-synth-s.onnx")
old = {p.key: p.value for p in OLD.metadata_props}["amot.source"].split("; upsampling by constant scales")[0]
assert old.count("twelve stages (") == 1 and old.endswith("with the pedestrian heatmap loss x2 at lr 1.5e-4)"), old
base = (old.replace("twelve stages (", "thirteen stages (").replace("+ 1500 steps)", "+ 1500 + 1800 steps)")
        [:-1] + "; stage 13 fine-tunes stage 12 as bundled on renderer version 7 with more `hard` scenes "
        "(0.65 of the pairs) and the pedestrian heatmap loss x2.5 at lr 1.5e-4)")
for name in ("amot-synth-s.onnx", "amot-synth-s-int8.onnx"):
    m = onnx.load(f"runs/new29/{name}")
    src = {p.key: p.value for p in m.metadata_props}["amot.source"]
    head, rest = src.split("; ", 1)
    assert head.startswith("amot-synth-s: JDESmall (1578334 params) fine-tuned from models/amot-synth-s.onnx"), head
    assert head.endswith("step 1800"), head
    if name == "amot-synth-s.onnx":
        assert make_upsampling_static(m, (416, 736)) == 3 and NOTE not in rest, rest
        rest = f"{NOTE}; {rest}"
    set_metadata(m, {"amot.source": f"{base}; {rest}"})
    save_atomic(m, f"models/{name}")
    print(name, "::", f"{base}; {rest}"[-700:])
