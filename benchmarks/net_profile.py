"""Where a contract ONNX model's network time goes: onnxruntime's per-node profile, by op type
and by node, as shares of the summed kernel time.

    python benchmarks/net_profile.py models/amot-synth-s-int8.onnx [--input-size 736x416] [--runs 40]

Runs the model ``--runs`` times on one synthetic ``uav`` frame (seed 1000) pre-processed at its
default input (or ``--input-size``, WIDTHxHEIGHT), with onnxruntime's profiler on, and prints the
share of each op type and of the ``--top`` most expensive nodes (after onnxruntime's graph
optimizations, so fused nodes carry their fused names). The profiler's own overhead inflates the
total; the shares are what to read. Writes nothing under ``benchmarks/results`` unless ``--out``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

import onnxruntime as ort

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.onnx_model import parse_input_size
from amot_cli.detect.preprocess import preprocess
from amot_cli.errors import AmotError
from amot_cli.synth import render_frames

KERNEL_SUFFIX = "_kernel_time"


def profile(model: str, input_hw: tuple[int, int] | None, runs: int, threads: int) -> tuple[Counter, Counter, float]:
    """(ms per run by op type, ms per run by (node, op type), total kernel ms per run). One session,
    with the runtime's threading (``OnnxDetector``: one inter-op thread, no spinning) and the
    profiler on; the frame is pre-processed with the runtime's ``preprocess`` from its metadata."""
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.enable_profiling = True
    with tempfile.TemporaryDirectory(prefix="amot-prof-") as tmp:
        opts.profile_file_prefix = os.path.join(tmp, "prof")
        sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
        meta = ModelMeta.from_props(dict(sess.get_modelmeta().custom_metadata_map), model)
        if input_hw:
            meta = dataclasses.replace(meta, input_hw=input_hw)
        tensor, _ = preprocess(render_frames("uav", seed=1000, num_frames=1, stride=1)[0], meta)
        name = sess.get_inputs()[0].name
        for _ in range(runs):
            sess.run(None, {name: tensor})
        events = json.loads(Path(sess.end_profiling()).read_text())
    by_op: Counter = Counter()
    by_node: Counter = Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith(KERNEL_SUFFIX):
            op = e.get("args", {}).get("op_name", "?")
            ms = e["dur"] / 1000.0 / runs
            by_op[op] += ms
            by_node[(e["name"][: -len(KERNEL_SUFFIX)], op)] += ms
    return by_op, by_node, sum(by_op.values())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--input-size", default=None, help="WIDTHxHEIGHT (default: the model's)")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here (.md)")
    args = ap.parse_args(argv)
    if not Path(args.model).is_file():
        print(f"error: {args.model}: no such file", file=sys.stderr)
        return 1
    hw = parse_input_size(args.input_size) if args.input_size else None
    try:
        by_op, by_node, total = profile(args.model, hw, args.runs, args.threads)
    except AmotError as exc:   # not a contract model (the message names it)
        print(f"error: {exc}", file=sys.stderr)
        return 1
    size = f"{hw[1]}x{hw[0]}" if hw else "its default input"
    lines = [f"Kernel time of `{Path(args.model).name}` at {size}, {args.runs} runs, {args.threads} threads: "
             f"{total:.2f} ms per run (profiler on)", "",
             "| op type | share |", "|---|---|"]
    lines += [f"| {op} | {ms / total:.1%} |" for op, ms in by_op.most_common()]
    lines += ["", "| node | op type | share |", "|---|---|---|"]
    lines += [f"| `{node}` | {op} | {ms / total:.1%} |" for (node, op), ms in by_node.most_common(args.top)]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
