"""Rewrite amot.source of runs/new22's files to name the eleven stages (as was done for stage 10)."""
import sys
import onnx
from export.onnx_export import save_atomic

steps = sys.argv[1]
d = sys.argv[2] if len(sys.argv) > 2 else "runs/new22"
stage10 = onnx.load("models/amot-synth-s.onnx", load_external_data=False)
old = {p.key: p.value for p in stage10.metadata_props}["amot.source"]
text = (old.replace("JDESmall (1578334 params, arch jde-small-hcf)", "JDESmall ({params} params, arch jde-small-thin-id8-hc8)")
        .replace("in ten stages (", "in eleven stages (")
        .replace("1800 + 2334 steps)", f"1800 + 2334 + {steps} steps)")
        .replace("stages 3-10", "stages 3-11").replace("stages 4-10", "stages 4-11").replace("stages 6-10", "stages 6-11")
        .replace("stages 7-10", "stages 7-11").replace("stages 8-10", "stages 8-11")
        .replace("stage 10 a stride-2 skip into the stride-4 neck)",
                 "stage 10 a stride-2 skip into the stride-4 neck; stage 11 runs the stride-4 part at 32 channels "
                 "(least-squares init from stage 10), lets the id head and a second class context read the stride-8 neck too, and takes an "
                 "800x448 input)"))
for name in ("amot-synth-s.onnx", "amot-synth-s-int8.onnx"):
    m = onnx.load(f"{d}/{name}")
    props = {p.key: p.value for p in m.metadata_props}
    src = props["amot.source"]
    params = src.split("JDESmall (")[1].split(" params")[0]
    tail = src[src.index("; int8 static"):] if "; int8 static" in src else ""
    props["amot.source"] = text.format(params=params) + tail
    del m.metadata_props[:]
    for k, v in props.items():
        m.metadata_props.add(key=k, value=v)
    save_atomic(m, f"{d}/{name}")
    print(name, props["amot.source"][:160], "...", props["amot.source"][-200:])
