"""Constant upsampling factors: nearest Resize nodes whose output size is computed from another
tensor's shape get fixed scales instead (same outputs, fewer ops).

    python -m export.static_resize IN.onnx OUT.onnx [--input WIDTHxHEIGHT]

The FPN of ``export.jde_small`` upsamples each level to its lateral's size
(``F.interpolate(size=lateral.shape[-2:])``), which the tracer writes as Shape -> Slice ->
Concat -> Resize(sizes). For a contract input (multiples of 32) every level is exactly twice the
one above, so ``scales = (1, 1, 2, 2)`` gives the same tensor, and onnxruntime runs the nearest
x2 without the shape arithmetic. Measured on the bundled ``amot-synth-s`` int8 file at 736x416:
network time x0.96 and x0.99 in two interleaved runs (``benchmarks/net_latency.py``, 100 and 200
frames; ``benchmarks/results/input_736/``).

The factors are not assumed: they are read from the tensors of one run at the model's input
size and kept only where a second run, one stride-32 step larger in each axis, gives the same
integer factors. The rewritten graph is then run at both sizes and must give bit-identical
outputs, or nothing is written. Written here rather than taken from a library: onnxruntime's
optimizers keep computed ``sizes`` as they are, and the export extra has no ONNX optimizer.

``--input`` also sets the file's default letterbox (``amot.input_size``) before the check.
"""
from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from google.protobuf.message import DecodeError
from numpy.typing import NDArray
from onnx import helper, numpy_helper

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.errors import AmotError
from amot_cli.sizes import parse_wh
from export.onnx_export import INPUT_NAME, save_atomic, set_metadata

STEP_PX = 32   # the contract's size multiple: the second check size is one step larger
NOTE = "upsampling by constant scales"   # what amot.source says of a rewritten file


def _run(model: onnx.ModelProto, input_hw: tuple[int, int], extra: Sequence[str] = ()) -> dict[str, NDArray]:
    """Every graph output (plus the tensors named in ``extra``) on one fixed random input (1, 3, H, W)."""
    probe = copy.deepcopy(model)
    known = {o.name for o in probe.graph.output}
    probe.graph.output.extend(helper.make_empty_tensor_value_info(n) for n in extra if n not in known)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL   # the graph as written
    opts.log_severity_level = 3
    sess = ort.InferenceSession(probe.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, *input_hw), dtype=np.float32)
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, {INPUT_NAME: x})))


def _computed_nearest_resizes(model: onnx.ModelProto) -> list[onnx.NodeProto]:
    """Resize nodes in nearest mode whose ``sizes`` (4th input) is not an initializer."""
    inits = {i.name for i in model.graph.initializer}
    out = []
    for n in model.graph.node:
        mode = next((helper.get_attribute_value(a) for a in n.attribute if a.name == "mode"), b"nearest")
        if n.op_type == "Resize" and mode == b"nearest" and len(n.input) == 4 and n.input[3] not in inits:
            out.append(n)
    return out


def _integer_factors(shapes: dict[str, NDArray], node: onnx.NodeProto) -> tuple[int, ...] | None:
    """Per-axis output / input size of Resize ``node`` in one run (``shapes``: tensor name ->
    its value), or None where an axis is not an integer multiple."""
    src, dst = shapes[node.input[0]].shape, shapes[node.output[0]].shape
    if len(src) != len(dst) or any(d % s for s, d in zip(src, dst)):
        return None
    return tuple(d // s for s, d in zip(src, dst))


def prune_dead_nodes(model: onnx.ModelProto) -> int:
    """Drop, in place, nodes and initializers no graph output depends on; returns nodes dropped."""
    graph = model.graph
    needed = {o.name for o in graph.output}
    keep = []
    for n in reversed(list(graph.node)):
        if any(o in needed for o in n.output):
            keep.append(n)
            needed.update(i for i in n.input if i)
    dropped = len(graph.node) - len(keep)
    del graph.node[:]
    graph.node.extend(reversed(keep))
    live = [i for i in graph.initializer if i.name in needed]
    del graph.initializer[:]
    graph.initializer.extend(live)
    produced = {o for n in graph.node for o in n.output} | {i.name for i in graph.input}
    infos = [v for v in graph.value_info if v.name in produced]   # shapes of tensors still made
    del graph.value_info[:]
    graph.value_info.extend(infos)
    return dropped


def make_upsampling_static(model: onnx.ModelProto, input_hw: tuple[int, int]) -> int:
    """Rewrite, in place, computed-size nearest Resizes into constant scales where the factors are
    integers and the same at ``input_hw`` and one step larger; returns how many were rewritten.
    Raises ValueError (and leaves ``model`` as it was) if the outputs would change."""
    resizes = _computed_nearest_resizes(model)
    if not resizes:
        return 0
    sizes = [tuple(input_hw), (input_hw[0] + STEP_PX, input_hw[1] + STEP_PX)]
    tensors = [n.input[0] for n in resizes] + [n.output[0] for n in resizes]
    runs = [_run(model, hw, tensors) for hw in sizes]
    rewritten = copy.deepcopy(model)
    nodes = {n.name: n for n in rewritten.graph.node}
    count = 0
    for r in resizes:
        factors = [_integer_factors(run, r) for run in runs]
        if factors[0] is None or factors[0] != factors[1]:
            continue
        name = f"{r.name or r.output[0]}_scales"
        rewritten.graph.initializer.append(numpy_helper.from_array(np.array(factors[0], np.float32), name))
        node = nodes[r.name] if r.name in nodes else next(n for n in rewritten.graph.node if n.output[0] == r.output[0])
        node.input[2] = name
        del node.input[3]
        count += 1
    if not count:
        return 0
    prune_dead_nodes(rewritten)
    for hw, before in zip(sizes, runs):
        after = _run(rewritten, hw)
        for out in model.graph.output:
            if not np.array_equal(before[out.name], after[out.name]):
                raise ValueError(f"constant upsampling changes output {out.name!r} at {hw[1]}x{hw[0]}")
    model.CopyFrom(rewritten)
    return count


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--input", default=None, help="also set the default letterbox WIDTHxHEIGHT (amot.input_size)")
    args = ap.parse_args(argv)
    if not args.src.is_file():
        print(f"error: {args.src}: no such file", file=sys.stderr)
        return 1
    try:
        model = onnx.load(str(args.src))
        hw = ModelMeta.from_props({p.key: p.value for p in model.metadata_props}, where=str(args.src)).input_hw
        if args.input:
            w, h = parse_wh(args.input, "--input", multiple_of=STEP_PX)
            hw = (h, w)
            set_metadata(model, {"amot.input_size": f"{h}x{w}"})
        n = make_upsampling_static(model, hw)
        if n:
            source = next((p.value for p in model.metadata_props if p.key == "amot.source"), "")
            set_metadata(model, {"amot.source": f"{source}; {NOTE}" if source else NOTE})
    except DecodeError as exc:
        print(f"error: {args.src}: not an ONNX model ({exc})", file=sys.stderr)
        return 1
    except AmotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"error: {args.src}: {exc}; nothing written", file=sys.stderr)
        return 1
    save_atomic(model, args.dst)
    print(f"{args.dst}: {n} Resize node(s) with constant scales, default input {hw[1]}x{hw[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
