"""Frames per second of the synthetic scene generator at 1280x720 (what feeds training).

    python benchmarks/synth_speed.py --frames 150 --repeats 3

Times ``iter_sequence`` per preset: full rendering, rendering + JPEG round trip (what training
sees), and ground truth only. Medians over repeats; writes ``benchmarks/results/synth_speed.{json,md}``.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from amot_cli.synth import iter_sequence

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import report_path  # noqa: E402


def fps(preset: str, frames: int, render: bool, jpeg: bool, seed: int) -> float:
    it = iter_sequence(preset, seed, frames, size=(1280, 720), render=render, jpeg=jpeg)
    next(it)  # scene construction (world texture) is not per-frame work
    t0 = time.perf_counter()
    n = sum(1 for _ in it)
    return n / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/synth_speed"))
    args = ap.parse_args()
    rows = []
    for preset in ("easy", "uav", "hard"):
        row = {"preset": preset}
        for name, render, jpeg in (("render", True, False), ("render_jpeg", True, True), ("gt_only", False, False)):
            row[name] = round(float(np.median([fps(preset, args.frames, render, jpeg, seed)
                                                for seed in range(args.repeats)])), 1)
        rows.append(row)
    load = os.getloadavg()[0]
    result = {"date": dt.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "load_avg_1min": round(load, 2), "command": "python " + " ".join(sys.argv), "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_path(args.out, ".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"Synthetic scene generator, frames/s at 1280x720 (median of {args.repeats} sequences of "
             f"{args.frames} frames); {result['date']}, {result['machine']}, load {load:.1f}", "",
             f"`{result['command']}`", "", "| preset | render | render + JPEG | ground truth only |",
             "|---|---|---|---|"]
    lines += [f"| {r['preset']} | {r['render']} | {r['render_jpeg']} | {r['gt_only']} |" for r in rows]
    report_path(args.out, ".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
