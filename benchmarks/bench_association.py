"""Speed of the AMOT association (Kalman + AMC responses + costs + lapjv + MTC) per frame.

Synthetic steady state, independent of any network: N objects on a jittered grid, a D = 128
ReID map at stride 4 (152 x 272 cells for a 1088 x 608 image, 96 x 168 for 672 x 384). The
map is *structured* like a trained network's (see ``World``): a smooth low-rank background
field plus each object's embedding on a 2 x 2 cell blob at its centre (random 128-d noise
maps have no such structure and would defeat the pruned response path). ~5 % of detections
are missed per frame (exercises MTC), ~10 % have a low score (stage 3). Timed:
``Tracker.update`` only (map generation is not). Medians over frames after a warm-up that
confirms every track and fills the MTC state buffers.

Both response paths run in the same worker, interleaved per size: ``dense`` (the full
(M x D) @ (D x HW) product + argmax, the previous implementation) and ``pruned`` (the default
"auto" path of ``amot_cli.tracking.response``: exact low-rank bound + candidates). With
``--real-maps FILE.npz`` (saved by a detector run; keys ``maps`` (T, D, HW), ``emb<t>``,
``score<t>``) it also times the bare response kernel on real maps and reports pruning rates.

    python benchmarks/bench_association.py [--frames 30] [--sizes 10 30 100 200 300]
        [--maps 152x272 96x168] [--blas-threads 1] [--real-maps /tmp/maps.npz]

Each BLAS thread count runs in its own subprocess (OPENBLAS_NUM_THREADS / OMP_NUM_THREADS set
before NumPy loads). Writes benchmarks/results/association.json and association.md.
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
from amot_cli.tracking import response as resp
from amot_cli.tracking.tracker import STEPS

DIM = 128
STRIDE = 4
METHODS = ("dense", "pruned")


def smooth_fields(rank: int, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """(rank, h*w) unit-variance random fields, box-blurred (8 cells) twice per axis."""
    f = rng.standard_normal((rank, h + 16, w + 16))
    for _ in range(2):
        c = np.cumsum(f, axis=1)
        f = (c[:, 8:] - c[:, :-8]) / 8
        c = np.cumsum(f, axis=2)
        f = (c[:, :, 8:] - c[:, :, :-8]) / 8
    f = f.reshape(rank, -1)
    return f / f.std(axis=1, keepdims=True)


class World:
    """N objects with identity vectors, moving at constant velocity, over a structured map.

    Background: mean vector + a rank-6 smooth field + 5 % per-channel noise (normalised), so
    cosine responses spread like a trained model's (median ~0.1-0.4, a few cells near 1).
    Objects: mean + 1.5 x a random identity vector, written on a 2 x 2 blob per object.
    """

    def __init__(self, n: int, map_hw: tuple[int, int], seed: int = 0) -> None:
        rng = self.rng = np.random.default_rng(seed)
        self.map_hw = map_hw
        self.image_wh = (map_hw[1] * STRIDE, map_hw[0] * STRIDE)
        iw, ih = self.image_wh
        cols = int(np.ceil(np.sqrt(n * iw / ih)))
        rows = int(np.ceil(n / cols))
        gx, gy = iw / cols, ih / rows
        cells = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2)[:n]
        self.size = np.minimum(gx, gy) * rng.uniform(0.35, 0.6, (n, 1)) * [1.0, 1.2]
        self.pos = (cells + 0.5) * [gx, gy] + rng.uniform(-0.1, 0.1, (n, 2)) * [gx, gy]
        self.vel = rng.normal(0, 0.6, (n, 2))
        mean = rng.standard_normal(DIM)
        v = mean + 1.5 * rng.standard_normal((n, DIM))
        self.vec = (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
        h, w = map_hw
        b = (mean[:, None] + rng.standard_normal((DIM, 6)) @ smooth_fields(6, h, w, rng)
             + 0.05 * rng.standard_normal((DIM, h * w))).astype(np.float32)
        self.base = b / np.linalg.norm(b, axis=0)

    def frame(self) -> tuple[Detections, ReidFrame]:
        rng, (mh, mw) = self.rng, self.map_hw
        self.pos = self.pos + self.vel
        n = len(self.pos)
        emb = self.vec + 0.02 * rng.standard_normal(self.vec.shape).astype(np.float32)
        emb /= np.linalg.norm(emb, axis=1, keepdims=True)
        emap = self.base.copy()
        reg = np.full((2, emap.shape[1]), 0.5, np.float32)
        g = np.clip(np.floor(self.pos / STRIDE).astype(int), 0, [mw - 2, mh - 2])
        for dy in (0, 1):
            for dx in (0, 1):
                emap[:, (g[:, 1] + dy) * mw + g[:, 0] + dx] = emb.T
        flat = g[:, 1] * mw + g[:, 0]
        reg[:, flat] = np.clip(self.pos / STRIDE - g, 0, 1).T
        keep = rng.random(n) > 0.05
        scores = np.where(rng.random(n) < 0.1, rng.uniform(0.25, 0.4, n), rng.uniform(0.5, 0.95, n))
        half = self.size / 2
        boxes = np.concatenate([self.pos - half, self.pos + half], 1) + rng.normal(0, 0.3, (n, 4))
        dets = Detections(boxes[keep].astype(np.float32), scores[keep].astype(np.float32),
                          np.full(keep.sum(), 4, np.int32), emb[keep])
        return dets, ReidFrame(emap, reg, self.map_hw, STRIDE)


def bench(n: int, frames: int, map_hw: tuple[int, int], warmup: int = 12) -> list[dict]:
    """Both response methods on the same frame sequence, interleaved frame by frame.

    Also checks exactness: both methods must give identical tracker outputs on every frame.
    Times: wall clock and this thread's CPU time (``time.thread_time``, which a loaded machine
    inflates less: it leaves out the time other processes held the core).
    """
    worlds = {m: World(n, map_hw, seed=n) for m in METHODS}
    trackers = {m: Tracker(TrackerConfig.preset("amot"), response_method="auto" if m == "pruned"
                           else "dense") for m in METHODS}
    totals: dict[str, list[float]] = {m: [] for m in METHODS}
    cpu: dict[str, list[float]] = {m: [] for m in METHODS}
    steps: dict[str, dict[str, list[float]]] = {m: {s: [] for s in STEPS} for m in METHODS}
    mismatched_frames = 0
    for k in range(warmup + frames):
        outs = {}
        for m in METHODS:
            dets, reid = worlds[m].frame()
            ih, iw = worlds[m].image_wh[1], worlds[m].image_wh[0]
            c0, t0 = time.thread_time(), time.perf_counter()
            outs[m] = trackers[m].update(dets, reid, (ih, iw))
            elapsed, used = time.perf_counter() - t0, time.thread_time() - c0
            if k >= warmup:
                totals[m].append(elapsed)
                cpu[m].append(used)
                for s in STEPS:
                    steps[m][s].append(trackers[m].last_timings[s])
        a, b = outs["dense"], outs["pruned"]
        mismatched_frames += not (np.array_equal(a.ids, b.ids) and np.array_equal(a.boxes_xyxy, b.boxes_xyxy))
    out = []
    for m in METHODS:
        out.append({"method": m, "map_hw": list(map_hw), "tracks": n, "detections": n,
                    "live_tracks": len(trackers[m].tracks),
                    "median_ms": float(np.median(totals[m])) * 1e3,
                    "cpu_median_ms": float(np.median(cpu[m])) * 1e3,
                    "p90_ms": float(np.percentile(totals[m], 90)) * 1e3,
                    "frames_with_different_outputs": mismatched_frames,
                    "steps_median_ms": {s: float(np.median(v)) * 1e3 for s, v in steps[m].items()},
                    "steps_share": {s: float(np.sum(steps[m][s]) / np.sum(totals[m])) for s in STEPS}})
    return out


def bench_real(path: Path, queries: int = 100, repeats: int = 3) -> dict:
    """Response kernel on real maps: per frame t, forward (top-score dets of t-1 vs E^t) and
    backward (top-score dets of t vs E^{t-1}); dense vs summarise + pruned; same run."""
    z = np.load(path)
    maps = z["maps"]
    res: dict[str, list[float]] = {"dense_ms": [], "summarize_ms": [], "pruned_ms": [],
                                   "candidates_per_query": [], "mismatches": []}
    for _ in range(repeats):
        for t in range(1, len(maps)):
            cur, prev = np.array(maps[t]), np.array(maps[t - 1])
            for x, tq in ((cur, t - 1), (prev, t)):
                q = np.ascontiguousarray(z[f"emb{tq}"][np.argsort(-z[f"score{tq}"])[:queries]])
                t0 = time.perf_counter()
                ref, _ = resp.argmax_cells(q, x, method="dense")
                t1 = time.perf_counter()
                s = resp.summarize(x)
                t2 = time.perf_counter()
                cells, _ = resp.argmax_cells(q, x, method="pruned", summary=s)
                t3 = time.perf_counter()
                res["dense_ms"].append((t1 - t0) * 1e3)
                res["summarize_ms"].append((t2 - t1) * 1e3)
                res["pruned_ms"].append((t3 - t2) * 1e3)
                res["candidates_per_query"].append(s.stats["candidates"] / len(q))
                res["mismatches"].append(int((cells != ref).sum() + (ref != (q @ x).argmax(1)).sum()))
    n_q = [min(queries, len(z[f"emb{t}"])) for t in range(len(maps))]
    return {"file": str(path), "map_hw": [int(v) for v in z["map_hw"]],
            "queries": float(np.median(n_q)),
            "pairs": len(res["dense_ms"]), "fallbacks": int(sum(c == 0 for c in res["candidates_per_query"])),
            "mismatches": int(sum(res["mismatches"])), "cells": int(maps.shape[2]),
            **{k + "_median": float(np.median(v)) for k, v in res.items() if k != "mismatches"},
            "candidates_per_query_max": float(np.max(res["candidates_per_query"]))}


def _parse_hw(text: str) -> tuple[int, int]:
    h, w = (int(v) for v in text.split("x"))
    return h, w


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100, 200, 300])
    ap.add_argument("--maps", type=_parse_hw, nargs="+", default=[(152, 272), (96, 168)])
    ap.add_argument("--blas-threads", type=int, nargs="+", default=[1])
    ap.add_argument("--real-maps", type=Path, nargs="*", default=[])
    ap.add_argument("--note", default="", help="free text for the results file (machine load)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        for path in args.real_maps:
            print(json.dumps({"real": bench_real(path)}), flush=True)
        for map_hw in args.maps:
            for n in args.sizes:
                for r in bench(n, args.frames, map_hw):
                    print(json.dumps(r), flush=True)
        return 0
    rows, real = [], []
    load_start = os.getloadavg()
    for threads in args.blas_threads:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
        cmd = [sys.executable, __file__, "--worker", "--frames", str(args.frames), "--sizes",
               *map(str, args.sizes), "--maps", *(f"{h}x{w}" for h, w in args.maps)]
        if args.real_maps:
            cmd += ["--real-maps", *map(str, args.real_maps)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            r = {"blas_threads": threads, **json.loads(line)}
            if "real" in r:
                real.append({"blas_threads": threads, **r["real"]})
                print(json.dumps(real[-1]), flush=True)
                continue
            rows.append(r)
            print(f"blas={threads} {r['map_hw'][0]}x{r['map_hw'][1]} {r['method']:6s} "
                  f"{r['tracks']:4d} tracks: median {r['median_ms']:7.2f} ms (cpu {r['cpu_median_ms']:7.2f})"
                  f"  p90 {r['p90_ms']:7.2f} ms  responses {r['steps_median_ms']['responses']:6.2f} ms"
                  f"  frames with different outputs {r['frames_with_different_outputs']}", flush=True)
        if proc.wait() != 0:
            return proc.returncode
    meta = {"date": dt.datetime.now().isoformat(timespec="seconds"), "nproc": os.cpu_count(),
            "load_avg_start": load_start, "load_avg_end": os.getloadavg(),
            "machine": platform.processor() or platform.machine(),
            "python": sys.version.split()[0], "numpy": np.__version__, "note": args.note,
            "command": "python benchmarks/bench_association.py " + " ".join(
                a for a, prev in zip(sys.argv[1:], [""] + sys.argv[1:]) if prev != "--note"
                and a != "--note"),
            "dim": DIM, "frames": args.frames, "rank": resp.RANK}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "association.json").write_text(json.dumps(
        {"meta": meta, "results": rows, "real_maps": real}, indent=2))
    (args.out / "association.md").write_text(_markdown(meta, rows, real))
    return 0


def _markdown(meta: dict, rows: list[dict], real: list[dict]) -> str:
    la = tuple(round(x, 2) for x in meta["load_avg_start"])
    lb = tuple(round(x, 2) for x in meta["load_avg_end"])
    lines = ["# Association speed (Tracker.update per frame)", "",
             f"- date: {meta['date']}", f"- machine: `nproc` = {meta['nproc']}, {meta['machine']}, "
             f"numpy {meta['numpy']}; load average at start {la}, at end {lb}",
             f"- note: {meta['note']}" if meta["note"] else "- note: -",
             f"- command: `{meta['command']}`",
             f"- D = {meta['dim']}, detections = tracks, preset amot, medians over {meta['frames']} "
             f"frames; maps: structured synthetic (smooth rank-6 background + 2x2 object blobs, "
             f"see `World`), not a network's",
             "- `dense`: full (M x D) @ (D x HW) product + argmax; `pruned`: the default path "
             f"(``response_method=\"auto\"``: exact two-level rank-{meta['rank']} bound -- blocks, then "
             "cells -- seeded by the tracker's hints, candidates evaluated exactly, dense fallback); "
             "both interleaved frame by frame in one process; `frames differing`: frames on which the "
             "two trackers' outputs differed (must be 0)", "",
             "Step columns: share of total time (median ms in brackets). `CPU ms`: this thread's "
             "CPU time (a loaded machine inflates wall time far more).", "",
             "| BLAS | map | method | tracks | median ms | CPU ms | p90 ms | frames differing | "
             + " | ".join(STEPS) + " |",
             "|---:|---|---|---:|---:|---:|---:|---:|" + "---:|" * len(STEPS)]
    for r in rows:
        shares = " | ".join(f"{100 * r['steps_share'][s]:.0f}% ({r['steps_median_ms'][s]:.2f})"
                            for s in STEPS)
        lines.append(f"| {r['blas_threads']} | {r['map_hw'][0]}x{r['map_hw'][1]} | {r['method']} | "
                     f"{r['tracks']} | {r['median_ms']:.2f} | {r.get('cpu_median_ms', float('nan')):.2f} | "
                     f"{r['p90_ms']:.2f} | {r.get('frames_with_different_outputs', '-')} | {shares} |")
    pairs = {}
    for r in rows:
        pairs.setdefault((r["blas_threads"], tuple(r["map_hw"]), r["tracks"]), {})[r["method"]] = r
    lines += ["", "Speed-up of the whole update (dense median / pruned median, same run):", "",
              "| BLAS | map | tracks | dense ms | pruned ms | speed-up | responses dense -> pruned ms |",
              "|---:|---|---:|---:|---:|---:|---|"]
    for (bt, hw, n), p in pairs.items():
        if len(p) == 2:
            d, q = p["dense"], p["pruned"]
            lines.append(f"| {bt} | {hw[0]}x{hw[1]} | {n} | {d['median_ms']:.2f} | {q['median_ms']:.2f} | "
                         f"{d['median_ms'] / q['median_ms']:.2f}x | "
                         f"{d['steps_median_ms']['responses']:.2f} -> {q['steps_median_ms']['responses']:.2f} |")
    if real:
        lines += ["", "## Response kernel on real ReID maps", "",
                  "Maps from a detector run saved to /tmp (not committed). Per frame pair: forward "
                  "(top-score detection embeddings of t-1 vs E^t) and backward (those of t vs "
                  "E^{t-1}); `summarize` is paid once per map and shared by both directions.", "",
                  "| BLAS | file | map | queries (median M) | pairs | dense ms | summarize ms | pruned ms | "
                  "dense / (pruned + summarize/2) | candidate cells per query (median, max) | "
                  "fallbacks | argmax mismatches |",
                  "|---:|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
        for r in real:
            ratio = r["dense_ms_median"] / (r["pruned_ms_median"] + r["summarize_ms_median"] / 2)
            lines.append(f"| {r['blas_threads']} | `{r['file']}` | {r['map_hw'][0]}x{r['map_hw'][1]} | "
                         f"{r['queries']:.0f} | {r['pairs']} | {r['dense_ms_median']:.2f} | "
                         f"{r['summarize_ms_median']:.2f} | {r['pruned_ms_median']:.2f} | {ratio:.2f}x | "
                         f"{r['candidates_per_query_median']:.1f}, {r['candidates_per_query_max']:.1f} "
                         f"of {r['cells']} | {r['fallbacks']} | {r['mismatches']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
