"""Pedestrians standing on a vehicle in the image, and what the detector makes of them: the finding
that led to renderer version 7.

    python benchmarks/results/render_v7/peds_on_vehicles.py [--model M] [PRESET:SEED:NUM_SEQS:FRAMES ...]
    PYTHONPATH=OLD_CHECKOUT python benchmarks/results/render_v7/peds_on_vehicles.py ...   # another renderer

For every evaluated pedestrian (``benchmarks/detection_ap.py``'s rules: visibility >= the preset's
``min_visibility``, outside ignored regions): whether its ground point (the bottom edge's centre
of its drawn figure) lies inside the drawn quad of a vehicle in view, and its outcome in
``ped_misses.py``'s terms (found: a pedestrian box with IoU >= 0.5 at any score above
``detection_ap.LOW``). Until version 7 neither kind heeded the other, so a pedestrian crossing a
road walked over the buses and cars in it, drawn on their roofs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.append(str(ROOT))   # after PYTHONPATH: an old checkout given there comes first
sys.path.insert(0, str(ROOT / "benchmarks" / "results" / "camera_v5"))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.synth import RENDER_VERSION  # noqa: E402
from benchmarks.detection_ap import LOW  # noqa: E402
from ped_misses import MODEL, PEDESTRIAN, pedestrian_outcomes  # noqa: E402


def inside_quads(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """(P, 2) points, (Q, 4, 2) convex quads (corners in order) -> (P,) inside any quad."""
    if not len(points) or not len(quads):
        return np.zeros(len(points), bool)
    edges = np.roll(quads, -1, axis=1) - quads
    rel = points[:, None, None, :] - quads[None]
    cross = edges[None, ..., 0] * rel[..., 1] - edges[None, ..., 1] * rel[..., 0]
    return ((cross >= 0).all(-1) | (cross <= 0).all(-1)).any(1)


def count(spec: str, det: OnnxDetector) -> dict[str, int]:
    preset, seed, num_seqs, frames = spec.split(":")
    c = {"evaluated": 0, "on a vehicle": 0, "missed": 0, "missed on a vehicle": 0}
    last = None   # (frame, its drawn quads, its objects' rows in them, the vehicles' quads)
    for f, scene, i, result in pedestrian_outcomes(preset, int(seed), int(num_seqs), int(frames), det):
        if last is None or last[0] is not f:
            polys, _ = scene.frame_polygons()
            index = {int(t): j for j, t in enumerate(scene.traffic.ids)}
            rows = np.array([index[int(t)] for t in f.ids], np.int64)
            last = (f, polys, rows, polys[rows[f.classes != PEDESTRIAN]])
        _, polys, rows, vehicles = last
        on = bool(inside_quads(polys[rows[i], 2:4].mean(0)[None], vehicles)[0])
        missed = result != "found"
        c["evaluated"] += 1
        c["on a vehicle"] += on
        c["missed"] += missed
        c["missed on a vehicle"] += on and missed
    return c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=MODEL)
    ap.add_argument("sets", nargs="*", default=["hard:6000:3:80", "hard:8000:3:80", "hard:3000:10:40",
                                                 "uav:20000:20:30"])
    args = ap.parse_args()
    det = OnnxDetector(str(args.model), threads=2, min_score=LOW)
    print(f"Evaluated pedestrians whose ground point lies on a vehicle's drawn quad, renderer version "
          f"{RENDER_VERSION}; missed: no pedestrian box with IoU >= 0.5 at any score above {LOW} "
          f"(`{args.model.name}`).\n")
    print("| set | evaluated | on a vehicle | missed | missed on a vehicle | miss rate on a vehicle / elsewhere |")
    print("|---|---|---|---|---|---|")
    for spec in args.sets:
        c = count(spec, det)
        on_rate = c["missed on a vehicle"] / max(c["on a vehicle"], 1)
        off_rate = (c["missed"] - c["missed on a vehicle"]) / max(c["evaluated"] - c["on a vehicle"], 1)
        print(f"| `{spec}` | {c['evaluated']} | {c['on a vehicle']} | {c['missed']} | {c['missed on a vehicle']} | "
              f"{on_rate:.2f} / {off_rate:.3f} |")


if __name__ == "__main__":
    main()
