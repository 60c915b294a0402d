"""Tiny ONNX graphs for the head-family tests, built with ``onnx.helper``.

:func:`make_head_model`: input ``images`` [1, 3, H, W]; each output is
``const + mask * max(images)`` -- a known constant, plus (where ``mask`` is 1) the largest
input value, so a test that feeds a frame of known brightness knows that entry too.
``metadata_props`` are the given contract keys.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

NEG = -100.0   # a bin logit whose softmax weight is e^-100 (0 in float32 sums)


def make_head_model(path: str | Path, outputs: dict[str, np.ndarray], props: dict[str, str],
                    input_hw: tuple[int, int], masks: dict[str, np.ndarray] | None = None,
                    opset: int = 17) -> Path:
    """Write the model; ``outputs`` name -> constant array (float32, batch axis included), in
    graph-output order; ``masks`` name -> same-shape 0/1 array of entries that add max(images)."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    masks = masks or {}
    nodes = [helper.make_node("ReduceMax", ["images"], ["peak"], keepdims=0)]
    inits, vinfo = [], []
    for name, const in outputs.items():
        const = np.asarray(const, np.float32)
        inits.append(numpy_helper.from_array(const, f"{name}_const"))
        mask = np.asarray(masks.get(name, np.zeros_like(const)), np.float32)
        inits.append(numpy_helper.from_array(mask, f"{name}_mask"))
        nodes += [helper.make_node("Mul", [f"{name}_mask", "peak"], [f"{name}_var"]),
                  helper.make_node("Add", [f"{name}_const", f"{name}_var"], [name])]
        vinfo.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(const.shape)))
    graph = helper.make_graph(
        nodes, "amot_heads_test",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, *input_hw])], vinfo, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 9
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def base_props(input_hw: tuple[int, int], classes: tuple[str, ...], head: str, family: dict[str, str],
               other: dict[str, str] | None = None) -> dict[str, str]:
    """Contract-2 metadata: default pre-processing keys, ``family`` as ``amot.<head>.<key>``,
    and ``other`` (full key names, e.g. ``amot.id_stride``)."""
    import json

    props = {"amot.contract": "2", "amot.head": head,
             "amot.input_size": f"{input_hw[0]}x{input_hw[1]}", "amot.classes": json.dumps(list(classes)),
             "amot.channel_order": "RGB", "amot.input_scale": repr(1 / 255), "amot.input_mean": "[0, 0, 0]",
             "amot.input_std": "[1, 1, 1]", "amot.pad_value": "127.5", "amot.source": "tests"}
    props.update({f"amot.{head}.{k}": v for k, v in family.items()})
    props.update(other or {})
    return props


def bins(v: float, n: int = 4) -> list[float]:
    """Logits of n = R+1 bins whose softmax expectation is ``v`` in [0, n-1] (weight 1 - frac
    on bin floor(v), frac on the next)."""
    lo = int(math.floor(v))
    out = [NEG] * n
    frac = v - lo
    if frac == 0:
        out[lo] = 0.0
    else:
        out[lo], out[lo + 1] = math.log(1 - frac), math.log(frac)
    return out


def uniform_frame(h: int, w: int, value: int) -> np.ndarray:
    """(h, w, 3) BGR uint8 frame of one grey value."""
    return np.full((h, w, 3), value, np.uint8)
