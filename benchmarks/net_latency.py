"""Network latency of contract ONNX models, interleaved (A B A B ...) on the same inputs.

    python benchmarks/net_latency.py models/amot-synth-s-int8.onnx OTHER-int8.onnx --frames 60 --threads 2

On a shared machine sequential runs see different loads; interleaving one ``session.run``
per model in turn gives each model the same conditions. Inputs: synthetic ``uav`` frames
(seed 1000) pre-processed as at run time at each model's default input size, or at each of
``--sizes`` (``672x384,864x480``: every model at every size, WIDTHxHEIGHT). Prints the median
ms per model (and size) and its ratio to the first; writes ``benchmarks/results/net_latency.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from amot_cli.detect.onnx_model import OnnxDetector, parse_input_size
from amot_cli.synth import render_frames

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import report_path  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", default=None, help="comma-separated WIDTHxHEIGHT input sizes (default: each model's own)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/net_latency"))
    args = ap.parse_args(argv)
    sizes = [parse_input_size(t) for t in args.sizes.split(",")] if args.sizes else [None]
    runs = [(m, hw) for m in args.models for hw in sizes]
    dets = [OnnxDetector(m, threads=args.threads, input_hw=hw) for m, hw in runs]
    images = render_frames("uav", seed=1000, num_frames=args.frames, stride=1)
    inputs = [[d.preprocess(im)[0] for im in images] for d in dets]
    ms: list[list[float]] = [[] for _ in dets]
    for k in range(args.frames):
        for i, d in enumerate(dets):
            t0 = time.perf_counter()
            d.run(inputs[i][k])
            ms[i].append((time.perf_counter() - t0) * 1000)
    med = [float(np.median(m[3:])) for m in ms]
    rows = [{"model": m, "input_hw": list(d.input_hw), "median_ms": round(v, 2), "ratio_to_first": round(v / med[0], 3)}
            for (m, _), d, v in zip(runs, dets, med)]
    result = {"command": "python " + " ".join(sys.argv), "frames": args.frames, "threads": args.threads,
              "loadavg": os.getloadavg(), "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_path(args.out, ".json").write_text(json.dumps(result, indent=2) + "\n")
    for r in rows:
        h, w = r["input_hw"]
        print(f"{r['model']} at {w}x{h}: {r['median_ms']:.1f} ms (x{r['ratio_to_first']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
