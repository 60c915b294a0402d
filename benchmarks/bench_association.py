"""Speed of the AMOT association (Kalman + AMC responses + costs + lapjv + MTC) per frame.

Synthetic steady state, independent of any network: N objects on a jittered grid in a
1088x608 image, D = 128 ReID map of 152 x 272 cells (stride 4), each object's embedding
written at its centre cell; ~5 % of detections missed per frame (exercises MTC), ~10 % low
score (stage 3). Timed: ``Tracker.update`` only (map generation is not). Medians over
frames after a warm-up that confirms every track and fills the MTC state buffers.

    python benchmarks/bench_association.py [--frames 30] [--sizes 10 30 100 200 300]

Each BLAS thread count in ``--blas-threads`` (default 1 and 2) runs in its own subprocess
(OPENBLAS_NUM_THREADS / OMP_NUM_THREADS set before NumPy loads). Writes
benchmarks/results/association.json and benchmarks/results/association.md.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from amot_cli.detections import Detections, ReidFrame
from amot_cli.tracking import Tracker, TrackerConfig
from amot_cli.tracking.tracker import STEPS

IMAGE_WH = (1088, 608)
MAP_HW = (152, 272)
DIM = 128
STRIDE = 4


class World:
    """N objects with identity vectors, moving at constant velocity."""

    def __init__(self, n: int, seed: int = 0) -> None:
        rng = self.rng = np.random.default_rng(seed)
        cols = int(np.ceil(np.sqrt(n * IMAGE_WH[0] / IMAGE_WH[1])))
        rows = int(np.ceil(n / cols))
        gx, gy = IMAGE_WH[0] / cols, IMAGE_WH[1] / rows
        cells = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2)[:n]
        self.size = np.minimum(gx, gy) * rng.uniform(0.35, 0.6, (n, 1)) * [1.0, 1.2]
        self.pos = (cells + 0.5) * [gx, gy] + rng.uniform(-0.1, 0.1, (n, 2)) * [gx, gy]
        self.vel = rng.normal(0, 0.6, (n, 2))
        v = rng.standard_normal((n, DIM))
        self.vec = (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
        b = rng.standard_normal((DIM, MAP_HW[0] * MAP_HW[1])).astype(np.float32)
        self.base = b / np.linalg.norm(b, axis=0)

    def frame(self) -> tuple[Detections, ReidFrame]:
        rng = self.rng
        self.pos = self.pos + self.vel
        n = len(self.pos)
        emb = self.vec + 0.02 * rng.standard_normal(self.vec.shape).astype(np.float32)
        emb /= np.linalg.norm(emb, axis=1, keepdims=True)
        emap = self.base.copy()
        reg = np.full((2, emap.shape[1]), 0.5, np.float32)
        g = np.clip(np.floor(self.pos / STRIDE).astype(int), 0, [MAP_HW[1] - 1, MAP_HW[0] - 1])
        flat = g[:, 1] * MAP_HW[1] + g[:, 0]
        emap[:, flat] = emb.T
        reg[:, flat] = (self.pos / STRIDE - g).T
        keep = rng.random(n) > 0.05
        scores = np.where(rng.random(n) < 0.1, rng.uniform(0.25, 0.4, n), rng.uniform(0.5, 0.95, n))
        half = self.size / 2
        boxes = np.concatenate([self.pos - half, self.pos + half], 1) + rng.normal(0, 0.3, (n, 4))
        dets = Detections(boxes[keep].astype(np.float32), scores[keep].astype(np.float32),
                          np.full(keep.sum(), 4, np.int32), emb[keep])
        return dets, ReidFrame(emap, reg, MAP_HW, STRIDE)


def bench(n: int, frames: int, preset: str, warmup: int = 12) -> dict:
    world = World(n, seed=n)
    tracker = Tracker(TrackerConfig.preset(preset))
    totals, steps = [], {s: [] for s in STEPS}
    n_tracks = []
    for k in range(warmup + frames):
        dets, reid = world.frame()
        t0 = time.perf_counter()
        tracker.update(dets, reid, (IMAGE_WH[1], IMAGE_WH[0]))
        elapsed = time.perf_counter() - t0
        if k >= warmup:
            totals.append(elapsed)
            for s in STEPS:
                steps[s].append(tracker.last_timings[s])
            n_tracks.append(len(tracker.tracks))
    med = {s: float(np.median(v)) * 1e3 for s, v in steps.items()}
    total = float(np.median(totals)) * 1e3
    return {"tracks": n, "detections": n, "preset": preset, "live_tracks": int(np.median(n_tracks)),
            "median_ms": total, "p90_ms": float(np.percentile(totals, 90)) * 1e3,
            "steps_median_ms": med,
            "steps_share": {s: float(np.sum(steps[s]) / np.sum(totals)) for s in STEPS}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100, 200, 300])
    ap.add_argument("--blas-threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        for preset in ("amot", "baseline"):
            for n in args.sizes:
                print(json.dumps(bench(n, args.frames, preset)), flush=True)
        return 0
    rows = []
    for threads in args.blas_threads:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
        cmd = [sys.executable, __file__, "--worker", "--frames", str(args.frames), "--sizes",
               *map(str, args.sizes)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            r = {"blas_threads": threads, **json.loads(line)}
            rows.append(r)
            share = " ".join(f"{s}={100 * r['steps_share'][s]:.0f}%" for s in STEPS)
            print(f"blas={threads} {r['preset']:8s} {r['tracks']:4d} tracks: median "
                  f"{r['median_ms']:7.2f} ms  p90 {r['p90_ms']:7.2f} ms  {share}", flush=True)
        if proc.wait() != 0:
            return proc.returncode
    meta = {"date": dt.datetime.now().isoformat(timespec="seconds"), "nproc": os.cpu_count(),
            "load_avg": os.getloadavg(), "machine": platform.processor() or platform.machine(),
            "python": sys.version.split()[0], "numpy": np.__version__,
            "command": "python benchmarks/bench_association.py " + " ".join(sys.argv[1:]),
            "image_wh": IMAGE_WH, "map_hw": MAP_HW, "dim": DIM, "frames": args.frames}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "association.json").write_text(json.dumps({"meta": meta, "results": rows},
                                                          indent=2))
    (args.out / "association.md").write_text(_markdown(meta, rows))
    return 0


def _markdown(meta: dict, rows: list[dict]) -> str:
    lines = ["# Association speed (Tracker.update per frame)", "",
             f"- date: {meta['date']}", f"- machine: `nproc` = {meta['nproc']}, "
             f"{meta['machine']}, load average at the end {tuple(round(x, 2) for x in meta['load_avg'])}",
             f"- command: `{meta['command']}`",
             f"- map {meta['map_hw'][0]}x{meta['map_hw'][1]}x{meta['dim']}, image "
             f"{meta['image_wh'][0]}x{meta['image_wh'][1]}, detections = tracks, medians over "
             f"{meta['frames']} frames", "",
             "Step columns: share of total time (median ms in brackets).", "",
             "| BLAS threads | preset | tracks | median ms | p90 ms | " + " | ".join(STEPS) + " |",
             "|---:|---|---:|---:|---:|" + "---:|" * len(STEPS)]
    for r in rows:
        shares = " | ".join(f"{100 * r['steps_share'][s]:.0f}% ({r['steps_median_ms'][s]:.2f})"
                            for s in STEPS)
        lines.append(f"| {r['blas_threads']} | {r['preset']} | {r['tracks']} | {r['median_ms']:.2f} | "
                     f"{r['p90_ms']:.2f} | {shares} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
