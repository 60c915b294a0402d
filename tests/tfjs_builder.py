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
