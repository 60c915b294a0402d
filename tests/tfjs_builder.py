"""Write small TF.js graph models (``model.json`` + one weight shard) for the converter tests.

:class:`TfjsBuilder` adds GraphDef nodes the way TF.js files spell them (attrs as JSON,
strings base64) and weights to one shard, float ones stored as float16 like the real package.
"""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np


def _s(text: str) -> dict:
    return {"s": base64.b64encode(text.encode()).decode()}


def _ints(values: list[int]) -> dict:
    return {"list": {"i": [str(v) for v in values]}}


class TfjsBuilder:
    def __init__(self, input_shape: tuple[int, ...]) -> None:
        self.nodes: list[dict] = []
        self.weights: list[tuple[str, np.ndarray]] = []
        self.input_shape = input_shape
        self.node("input_1", "Placeholder", [])

    def node(self, name: str, op: str, inputs: list[str], **attrs: dict) -> str:
        self.nodes.append({"name": name, "op": op, "input": inputs, "attr": attrs})
        return name

    def const(self, name: str, value: np.ndarray) -> str:
        self.weights.append((name, np.asarray(value)))
        return self.node(name, "Const", [])

    def conv(self, name: str, x: str, filt: np.ndarray, bias: np.ndarray | None = None,
             strides: int = 1, padding: str = "VALID", depthwise: bool = False) -> str:
        """NHWC convolution (filter HWIO, or HW-C-multiplier when depthwise) + bias Add."""
        w = self.const(f"{name}/w", filt.astype(np.float32))
        op = "DepthwiseConv2dNative" if depthwise else "Conv2D"
        out = self.node(name, op, [x, w], data_format=_s("NHWC"), padding=_s(padding),
                        strides=_ints([1, strides, strides, 1]), dilations=_ints([1, 1, 1, 1]))
        if bias is not None:
            b = self.const(f"{name}/b", bias.astype(np.float32))
            out = self.node(f"{name}/add", "Add", [out, b])
        return out

    def transpose(self, name: str, x: str, perm: list[int]) -> str:
        return self.node(name, "Transpose", [x, self.const(f"{name}/perm", np.array(perm, np.int32))])

    def save(self, folder: str | Path, outputs: list[str]) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        blob, manifest = b"", []
        for name, value in self.weights:
            entry = {"name": name, "shape": list(value.shape)}
            if value.dtype.kind == "f":
                entry.update(dtype="float32", quantization={"dtype": "float16",
                                                             "original_dtype": "float32"})
                blob += value.astype(np.float16).tobytes()
            else:
                entry["dtype"] = "int32"
                blob += value.astype(np.int32).tobytes()
            manifest.append(entry)
        (folder / "model.bin").write_bytes(blob)
        dims = [{"size": str(d)} for d in self.input_shape]
        spec = {"format": "graph-model", "generatedBy": "tests",
                "signature": {"inputs": {"input_1:0": {"name": "input_1:0", "dtype": "DT_FLOAT",
                                                       "tensorShape": {"dim": dims}}},
                              "outputs": {f"{o}:0": {"name": f"{o}:0"} for o in outputs}},
                "modelTopology": {"node": self.nodes},
                "weightsManifest": [{"paths": ["model.bin"], "weights": manifest}]}
        path = folder / "model.json"
        path.write_text(json.dumps(spec))
        return path


def f16(a: np.ndarray) -> np.ndarray:
    """The float16 round trip the shard applies to float weights."""
    return a.astype(np.float16).astype(np.float32)


def nanodet_like(tmp_path: Path, weight_std: float = 1.0) -> Path:
    """A NanoDet-like graph: two GFL levels (strides 8 and 16), 2 classes, reg_max 1, a
    4-channel neck; filters N(0, weight_std), biases N(0, 1) (seed 2), stored as float16."""
    rng = np.random.default_rng(2)
    g = TfjsBuilder((1, 3, 32, 32))
    nhwc = g.transpose("t0", "input_1", [0, 2, 3, 1])
    a = g.conv("ca", nhwc, f16(rng.normal(size=(8, 8, 3, 4)) * weight_std), f16(rng.normal(size=4)),
               strides=8)
    b = g.conv("cb", nhwc, f16(rng.normal(size=(8, 8, 3, 4)) * weight_std), None, strides=8)
    neck8 = g.transpose("n8", g.node("neck", "Add", [a, b]), [0, 3, 1, 2])
    outs = []
    for i, src in enumerate([neck8, None]):
        if src is None:  # level 16: pool the neck
            src = g.transpose("n16", g.node("p16", "MaxPool", [g.transpose("tp", neck8, [0, 2, 3, 1])],
                                            data_format={"s": "TkhXQw=="}, padding={"s": "VkFMSUQ="},
                                            ksize={"list": {"i": ["1", "2", "2", "1"]}},
                                            strides={"list": {"i": ["1", "2", "2", "1"]}}), [0, 3, 1, 2])
        h = g.conv(f"head{i}", g.transpose(f"h{i}t", src, [0, 2, 3, 1]), f16(rng.normal(size=(1, 1, 4, 10)) * weight_std),
                   f16(rng.normal(size=10)))
        hn = g.transpose(f"head{i}n", h, [0, 3, 1, 2])
        s = g.node(f"split{i}", "SplitV", [hn, g.const(f"sz{i}", np.array([2, 8])), g.const(f"ax{i}", np.array(1))])
        outs.append(g.node(f"sig{i}", "Sigmoid", [s]))
    return g.save(tmp_path, outs)
