"""Fuse float convs that read one tensor into one Conv and a Split (same outputs, one pass).

    python -m export.fuse_heads IN.onnx OUT.onnx

After :func:`export.quantize.quantize_int8` the CenterNet heads' last convs (``hm``, ``wh``,
``reg``; until 2026-12-25 ``id`` too) stay float, and each reads the same dequantized stride-4
map: one pass over it per head. One Conv with their output channels stacked, then a Split into the original output names,
computes the same dot product for every output channel. Measured on the bundled
``amot-synth-s`` int8 file (stage 11): outputs bit-identical to the unfused file on random and
real frames, network time x0.97 (``benchmarks/net_latency.py``, 150 frames interleaved, twice).

The ``hm`` bias (:data:`export.calibrate_hm.HM_BIAS`) is not folded into the fused conv: it is
added after the Split (reshaped to (1, C, 1, 1); onnxruntime folds the reshape of a constant),
so ``export.calibrate_hm`` still finds and shifts its one value per class. A fused file is for
running; ``amot train --init`` reads the float export (``model.onnx``), which stays unfused.

Written here rather than taken from a library: onnxruntime's graph optimizations (on in the
measurement above) do not merge sibling convs, and the export extra does not otherwise need an
ONNX optimizer package.
"""
from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx
from onnx import helper, numpy_helper

from export.calibrate_hm import HM_BIAS

SEPARATE_BIASES: tuple[str, ...] = (HM_BIAS,)   # the bias export.calibrate_hm shifts
NOTE = "float head convs fused"   # what amot.source says of a fused file


def _float_convs(model: onnx.ModelProto) -> list[onnx.NodeProto]:
    """Conv nodes whose weight and bias are float initializers (not DequantizeLinear outputs)."""
    inits = {i.name: i for i in model.graph.initializer}
    return [n for n in model.graph.node
            if n.op_type == "Conv" and len(n.input) == 3 and n.input[1] in inits and n.input[2] in inits
            and inits[n.input[1]].data_type == onnx.TensorProto.FLOAT]


def fuse_sibling_convs(model: onnx.ModelProto, separate_biases: Sequence[str] = SEPARATE_BIASES) -> int:
    """Fuse, in place, every group of >= 2 float convs with one input and the same attributes;
    returns how many groups were fused. A bias named in ``separate_biases`` keeps its
    initializer and is added after the Split."""
    graph = model.graph
    inits = {i.name: i for i in graph.initializer}
    uses = defaultdict(int)
    for n in graph.node:
        for name in n.input:
            uses[name] += 1
    groups: dict[tuple, list[onnx.NodeProto]] = defaultdict(list)
    for n in _float_convs(model):
        attrs = tuple(sorted((a.name, str(helper.get_attribute_value(a))) for a in n.attribute))
        groups[(n.input[0], attrs)].append(n)
    fused = 0
    for (source, _), convs in groups.items():
        if len(convs) < 2:
            continue
        weights = [numpy_helper.to_array(inits[c.input[1]]) for c in convs]
        biases = [numpy_helper.to_array(inits[c.input[2]]) for c in convs]
        if len({w.shape[1:] for w in weights}) != 1:
            continue
        tag = f"fused_conv_{fused}"
        split_outputs, extra = [], []
        for c, b in zip(convs, biases):
            if c.input[2] in separate_biases:
                raw = f"{c.output[0]}_before_bias"
                split_outputs.append(raw)
                shape = np.array([1, b.shape[0], 1, 1], np.int64)
                graph.initializer.append(numpy_helper.from_array(shape, f"{tag}_{c.input[2]}_shape"))
                extra += [helper.make_node("Reshape", [c.input[2], f"{tag}_{c.input[2]}_shape"],
                                           [f"{c.input[2]}_nchw"], name=f"{c.name}_bias_reshape"),
                          helper.make_node("Add", [raw, f"{c.input[2]}_nchw"], [c.output[0]], name=f"{c.name}_bias")]
            else:
                split_outputs.append(c.output[0])
        bias = np.concatenate([np.zeros_like(b) if c.input[2] in separate_biases else b
                               for c, b in zip(convs, biases)])
        graph.initializer.extend([
            numpy_helper.from_array(np.concatenate(weights), f"{tag}.weight"),
            numpy_helper.from_array(bias, f"{tag}.bias"),
            numpy_helper.from_array(np.array([w.shape[0] for w in weights], np.int64), f"{tag}.split")])
        conv = helper.make_node("Conv", [source, f"{tag}.weight", f"{tag}.bias"], [f"{tag}_out"], name=f"/{tag}/Conv")
        conv.attribute.extend(convs[0].attribute)
        split = helper.make_node("Split", [f"{tag}_out", f"{tag}.split"], split_outputs, axis=1, name=f"/{tag}/Split")
        at = min(list(graph.node).index(c) for c in convs)
        for c in convs:
            graph.node.remove(c)
        for k, node in enumerate([conv, split, *extra]):
            graph.node.insert(at + k, node)
        for c in convs:   # weights and biases nobody else reads
            for name in (c.input[1], c.input[2]):
                if uses[name] == 1 and name not in separate_biases:
                    graph.initializer.remove(inits[name])
        fused += 1
    if fused:
        onnx.checker.check_model(model)
    return fused


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    args = ap.parse_args(argv)
    from export.onnx_export import save_atomic, set_metadata

    try:
        model = onnx.load_model(str(args.src))
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same one-line error
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        print(f"fuse_heads: error: {args.src}: not a readable ONNX file ({why})", file=sys.stderr)
        return 1
    n = fuse_sibling_convs(model)
    source = {p.key: p.value for p in model.metadata_props}.get("amot.source")
    if n and source is not None and NOTE not in source:
        set_metadata(model, {"amot.source": f"{source}; {NOTE}"})
    save_atomic(model, args.dst)
    print(f"{args.dst}: {n} group(s) of sibling convs fused")
    return 0


if __name__ == "__main__":
    sys.exit(main())
