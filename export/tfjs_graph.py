"""Run a TF.js graph model (``model.json`` + weight shards) as a torch module.

TF.js graph models are TensorFlow GraphDefs in JSON with the weights in binary shards. The
usual route to ONNX is ``tf2onnx --tfjs``, which needs ``tensorflow`` (a ~500 MB wheel that
pins its own numpy) and, for these files, hand repairs of attributes the TF.js export drops.
This module does the small part we need itself: it parses the graph, dequantises the weights
and evaluates the nodes with torch ops, so a converted network can be fine-tuned, extended
(e.g. with an appearance head) and exported with ``torch.onnx.export`` like any torch model.

Tensors keep TensorFlow's semantics (layouts included); NHWC convolutions run as NCHW torch
convolutions between permutes, and a permute that undoes the one that produced its input
returns that input, so the NCHW -> NHWC -> NCHW round trips the ONNX-to-TF conversion left in
these graphs vanish from the traced graph. Only the ops real-time detector graphs use are
implemented; any other op is a clear error naming it.
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

_DTYPES = {"float32": np.float32, "int32": np.int32, "bool": np.bool_, "uint8": np.uint8,
           "int64": np.int64}
_QDTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float16": np.float16}


class TfjsError(ValueError):
    """A TF.js file that cannot be read or an op this interpreter does not implement."""


@dataclass
class TfjsNode:
    """One GraphDef node: ``inputs`` are tensor names (``node`` or ``node:k``), attrs raw JSON."""

    name: str
    op: str
    inputs: list[str]
    attrs: dict


@dataclass
class TfjsGraph:
    """A parsed graph: nodes by name (file order kept), constant tensors by name, signature."""

    nodes: dict[str, TfjsNode]
    weights: dict[str, NDArray]
    inputs: list[str]
    outputs: list[str]
    input_shape: tuple[int, ...] | None = None  # the signature's input shape, when it has one


def load_tfjs(model_json: str | Path) -> TfjsGraph:
    """Parse ``model.json`` and its weight shards (float16 / uint8 / uint16 quantised weights
    are dequantised to float32)."""
    path = Path(model_json)
    try:
        spec = json.loads(path.read_text())
        topo = spec["modelTopology"]
        manifest = spec["weightsManifest"]
    except (OSError, ValueError, KeyError) as exc:
        raise TfjsError(f"{path}: not a TF.js graph model ({exc})") from None
    nodes = {}
    for raw in topo["node"]:
        inputs = [i for i in raw.get("input", []) if not i.startswith("^")]  # drop control deps
        nodes[raw["name"]] = TfjsNode(raw["name"], raw["op"], inputs, raw.get("attr", {}))
    weights: dict[str, NDArray] = {}
    for group in manifest:
        blob = b"".join((path.parent / p).read_bytes() for p in group["paths"])
        offset = 0
        for w in group["weights"]:
            count = int(np.prod(w["shape"], dtype=np.int64))
            quant = w.get("quantization")
            dtype = np.dtype(_QDTYPES[quant["dtype"]] if quant else _DTYPES[w["dtype"]])
            size = count * dtype.itemsize
            if offset + size > len(blob):
                raise TfjsError(f"{path}: weight shards end inside {w['name']}")
            arr = np.frombuffer(blob, dtype, count, offset).reshape(w["shape"])
            offset += size
            if quant and quant["dtype"] == "float16":
                arr = arr.astype(np.float32)
            elif quant:
                arr = arr.astype(np.float32) * quant["scale"] + quant["min"]
            weights[w["name"]] = arr
    sig = spec.get("signature", {})
    shape = None
    for entry in sig.get("inputs", {}).values():
        dims = [int(d.get("size", -1)) for d in entry.get("tensorShape", {}).get("dim", [])]
        shape = tuple(dims) if dims and all(d > 0 for d in dims) else None
    return TfjsGraph(nodes, weights, [k.split(":")[0] for k in sig.get("inputs", {})],
                     [k.split(":")[0] for k in sig.get("outputs", {})], shape)


def _attr_ints(node: TfjsNode, key: str) -> list[int]:
    return [int(v) for v in node.attrs.get(key, {}).get("list", {}).get("i", [])]


def _attr_str(node: TfjsNode, key: str, default: str = "") -> str:
    raw = node.attrs.get(key, {}).get("s")
    return base64.b64decode(raw).decode() if raw else default


def _attr_float(node: TfjsNode, key: str, default: float) -> float:
    return float(node.attrs.get(key, {}).get("f", default))


def _attr_bool(node: TfjsNode, key: str, default: bool = False) -> bool:
    return bool(node.attrs.get(key, {}).get("b", default))


class TfjsModule(nn.Module):
    """Evaluates the graph from its single input to the tensors named in ``outputs``.

    Float constants of rank >= 1 become parameters (so the network can be fine-tuned); integer
    constants (shapes, axes, paddings, permutations) stay NumPy. ``forward(images)`` returns
    the requested tensors in order. A bias ``Add`` directly after a convolution is folded into
    the convolution.
    """

    def __init__(self, graph: TfjsGraph, outputs: list[str], input_name: str | None = None) -> None:
        super().__init__()
        self.graph = graph
        self.outputs = list(outputs)
        self.input_name = input_name or (graph.inputs[0] if graph.inputs else next(
            n.name for n in graph.nodes.values() if n.op == "Placeholder"))
        self.params = nn.ParameterDict()
        self._param_key: dict[str, str] = {}
        for name, arr in graph.weights.items():
            if arr.dtype == np.float32 and arr.ndim >= 1 and arr.size > 1:
                key = f"w{len(self._param_key)}"
                self.params[key] = nn.Parameter(torch.from_numpy(np.array(arr)))
                self._param_key[name] = key
        self._order = self._topological(self.outputs)
        self._conv_bias = self._fold_bias_adds()
        # Resize targets are constants of the size the graph was exported at: run that size once
        # to turn each into the scale factor it implies (other input sizes then work too).
        self._resize_factor: dict[str, tuple[float, float]] | None = None
        self._recording = False
        if any(graph.nodes[n].op == "ResizeBilinear" for n in self._order):
            if graph.input_shape is None:
                raise TfjsError("the graph resizes by constant sizes but its signature has no input shape")
            factors: dict[str, tuple[float, float]] = {}
            self._resize_factor = factors
            self._recording = True
            with torch.no_grad():
                self.forward(torch.zeros(graph.input_shape))
            self._recording = False

    def _topological(self, targets: list[str]) -> list[str]:
        order: list[str] = []
        seen: set[str] = set()
        stack = [(t.split(":")[0], False) for t in reversed(targets)]
        while stack:
            name, done = stack.pop()
            if done:
                order.append(name)
                continue
            if name in seen:
                continue
            seen.add(name)
            if name not in self.graph.nodes:
                raise TfjsError(f"tensor {name!r} is not in the graph")
            stack.append((name, True))
            stack.extend((i.split(":")[0], False) for i in reversed(self.graph.nodes[name].inputs))
        return order

    def _fold_bias_adds(self) -> dict[str, str]:
        """conv node -> bias constant name, for ``Add(conv, bias)`` where the Add is the
        conv's only consumer inside the evaluated part of the graph."""
        consumers: dict[str, list[str]] = {}
        for name in self._order:
            for i in self.graph.nodes[name].inputs:
                consumers.setdefault(i.split(":")[0], []).append(name)
        folded = {}
        for name in self._order:
            node = self.graph.nodes[name]
            if node.op not in ("Add", "AddV2", "BiasAdd") or len(node.inputs) != 2:
                continue
            src, bias = node.inputs
            src_node = self.graph.nodes.get(src)
            if (src_node is not None and src_node.op in ("Conv2D", "DepthwiseConv2dNative")
                    and consumers.get(src) == [name] and bias in self.graph.weights
                    and self.graph.weights[bias].ndim == 1):
                folded[src] = bias
        return folded

    def const(self, name: str) -> torch.Tensor | NDArray:
        """A constant: the parameter for float tensors, else the NumPy value."""
        key = self._param_key.get(name)
        return self.params[key] if key is not None else self.graph.weights[name]

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        values: dict[str, object] = {self.input_name: images}
        # id(permuted tensor) -> (its source, the permutation, the permuted tensor itself). The
        # entry holds the permuted tensor so that its id cannot be reused by another tensor
        # while the entry exists (a freed temporary's id can be, which once returned a stale
        # source of another layer's shape).
        self._parents: dict[int, tuple[torch.Tensor, tuple[int, ...], torch.Tensor]] = {}
        folded_adds = {src for src in self._conv_bias}
        for name in self._order:
            node = self.graph.nodes[name]
            if name in values:
                continue
            if node.op == "Const":
                values[name] = self.const(name)
                continue
            args = [self._value(values, i) for i in node.inputs]
            if node.op in ("Add", "AddV2", "BiasAdd") and node.inputs[0] in folded_adds:
                values[name] = args[0]  # the bias is already inside the convolution
                continue
            values[name] = self._run(node, args)
        self._parents = {}
        return [self._value(values, o) for o in self.outputs]

    @staticmethod
    def _value(values: dict[str, object], tensor: str) -> object:
        name, _, index = tensor.partition(":")
        value = values[name]
        if isinstance(value, (list, tuple)):
            return value[int(index or 0)]
        return value

    def _permute(self, x: torch.Tensor, perm: tuple[int, ...]) -> torch.Tensor:
        parent = self._parents.get(id(x))
        if (parent is not None and parent[2] is x
                and tuple(parent[1][p] for p in perm) == tuple(range(len(perm)))):
            return parent[0]
        out = x.permute(*perm)
        self._parents[id(out)] = (x, perm, out)
        return out

    def _run(self, node: TfjsNode, args: list) -> object:  # noqa: C901 - one branch per op
        op = node.op
        if op in ("Identity", "StopGradient"):
            return args[0]
        if op == "Transpose":
            return self._permute(args[0], tuple(int(v) for v in np.asarray(args[1])))
        if op in ("Conv2D", "DepthwiseConv2dNative"):
            return self._conv(node, args[0], args[1])
        if op in ("Add", "AddV2", "BiasAdd"):
            return _as_tensor(args[0]) + _as_tensor(args[1])
        if op == "Sub":
            return _as_tensor(args[0]) - _as_tensor(args[1])
        if op == "Mul":
            return _as_tensor(args[0]) * _as_tensor(args[1])
        if op == "LeakyRelu":
            return F.leaky_relu(args[0], _attr_float(node, "alpha", 0.2))
        if op == "Relu":
            return F.relu(args[0])
        if op == "Relu6":
            return F.relu6(args[0])
        if op == "Sigmoid":
            return torch.sigmoid(args[0])
        if op in ("Pad", "PadV2", "MirrorPad"):
            pads = np.asarray(args[1]).reshape(-1, 2)
            flat = [int(v) for pair in pads[::-1] for v in pair]
            if op == "MirrorPad":
                return F.pad(args[0], flat, mode="reflect")
            value = float(np.asarray(args[2]).reshape(-1)[0]) if op == "PadV2" else 0.0
            return F.pad(args[0], flat, value=value)
        if op == "ConcatV2":
            axis = int(np.asarray(args[-1]))
            return torch.cat([_as_tensor(a) for a in args[:-1]], dim=axis)
        if op in ("MaxPool", "AvgPool"):
            return self._pool(node, args[0])
        if op == "ResizeBilinear":
            return self._resize(node, args[0], np.asarray(args[1]))
        if op == "SplitV":
            sizes = [int(v) for v in np.asarray(args[1])]
            return list(torch.split(args[0], sizes, dim=int(np.asarray(args[2]))))
        if op == "Reshape":
            return args[0].reshape([int(v) for v in np.asarray(args[1])])
        raise TfjsError(f"TF.js op {op!r} (node {node.name}) is not implemented")

    def _nchw(self, x: torch.Tensor, data_format: str) -> torch.Tensor:
        return self._permute(x, (0, 3, 1, 2)) if data_format == "NHWC" else x

    def _back(self, y: torch.Tensor, data_format: str) -> torch.Tensor:
        return self._permute(y, (0, 2, 3, 1)) if data_format == "NHWC" else y

    def _conv(self, node: TfjsNode, x: torch.Tensor, filt: torch.Tensor) -> torch.Tensor:
        fmt = _attr_str(node, "data_format", "NHWC")
        hw = slice(1, 3) if fmt == "NHWC" else slice(2, 4)
        strides = _attr_ints(node, "strides")[hw] or [1, 1]
        dilations = _attr_ints(node, "dilations")[hw] or [1, 1]
        padding = _attr_str(node, "padding", "VALID")
        if padding not in ("VALID", "SAME"):
            raise TfjsError(f"node {node.name}: padding {padding!r} is not implemented")
        xin = self._nchw(x, fmt)
        if node.op == "DepthwiseConv2dNative":  # filter [kh, kw, cin, mult]
            kh, kw, cin, mult = filt.shape
            weight = filt.permute(2, 3, 0, 1).reshape(cin * mult, 1, kh, kw)
            groups = cin
        else:  # filter [kh, kw, cin, cout]
            weight = filt.permute(3, 2, 0, 1)
            groups = xin.shape[1] // weight.shape[1]
        if padding == "SAME":
            xin = _same_pad(xin, weight.shape[2:], strides, dilations)
        bias_name = self._conv_bias.get(node.name)
        bias = _as_tensor(self.const(bias_name)) if bias_name else None
        y = F.conv2d(xin, weight, bias, stride=strides, dilation=dilations, groups=groups)
        return self._back(y, fmt)

    def _pool(self, node: TfjsNode, x: torch.Tensor) -> torch.Tensor:
        fmt = _attr_str(node, "data_format", "NHWC")
        hw = slice(1, 3) if fmt == "NHWC" else slice(2, 4)
        kernel, strides = _attr_ints(node, "ksize")[hw], _attr_ints(node, "strides")[hw]
        xin = self._nchw(x, fmt)
        if _attr_str(node, "padding", "VALID") == "SAME":
            xin = _same_pad(xin, kernel, strides, [1, 1],
                            value=float("-inf") if node.op == "MaxPool" else 0.0)
        pool = F.max_pool2d if node.op == "MaxPool" else F.avg_pool2d
        return self._back(pool(xin, kernel, strides), fmt)

    def _resize(self, node: TfjsNode, x: torch.Tensor, size: NDArray) -> torch.Tensor:
        """NHWC bilinear resize (half-pixel centres) by the scale factor that the constant
        target size implied at the graph's own input size."""
        if _attr_bool(node, "align_corners"):
            raise TfjsError(f"node {node.name}: align_corners resize is not implemented")
        xin = self._nchw(x, "NHWC")
        assert self._resize_factor is not None
        if self._recording:
            self._resize_factor[node.name] = (int(size[0]) / int(xin.shape[2]),
                                              int(size[1]) / int(xin.shape[3]))
        y = F.interpolate(xin, scale_factor=self._resize_factor[node.name], mode="bilinear",
                          align_corners=False)
        return self._back(y, "NHWC")


def _as_tensor(v: object) -> torch.Tensor:
    return v if isinstance(v, torch.Tensor) else torch.as_tensor(np.asarray(v))


def _same_pad(x: torch.Tensor, kernel: object, strides: list[int], dilations: list[int],
              value: float = 0.0) -> torch.Tensor:
    """TensorFlow 'SAME' padding (extra pixel at the bottom/right) for an NCHW tensor."""
    pads = []
    for dim, k, s, d in zip(x.shape[2:], kernel, strides, dilations):
        eff = (int(k) - 1) * d + 1
        out = -(-int(dim) // s)
        total = max((out - 1) * s + eff - int(dim), 0)
        pads.append((total // 2, total - total // 2))
    return F.pad(x, [pads[1][0], pads[1][1], pads[0][0], pads[0][1]], value=value)
