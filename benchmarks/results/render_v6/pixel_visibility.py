"""How far the 25-point visibility rule is from the pixels: each pedestrian's share of its drawn
figure that the final frame shows, against the ground truth's visibility.

    python benchmarks/results/render_v6/pixel_visibility.py [--model M] [PRESET:SEED:NUM_SEQS:FRAMES ...] > pixel_visibility.md

Renderer version 6 estimates an object's visibility from 25 body sample points over its drawn
quad (``render.body_points``). For an upright pedestrian 6 of them fall on background (the outer
columns of the head and leg rows), so a canopy over only those points lowers its visibility, and
one over its body but not those points raises it. This script measures the error where it
matters, at the evaluation's threshold (the preset's ``min_visibility``).

Pixel-exact visibility: a label image is painted in ``render.draw_order`` (each object's shadow
as background, then its body as its own label), then the bridges and trees, as ``draw_frame``
paints them; an object's visibility is its label's pixel count over the pixel count of its body
painted alone. A pedestrian's body is ``render.pedestrian_shapes``'s legs, torso and head; a
vehicle's, its quad (the truck's cab and box cover 95-100 % of it). Drawn without anti-aliasing,
at OpenCV's 1/16 px precision. Pedestrians only; ignored regions left out as in
``benchmarks/detection_ap.py``.

With ``--model``, each evaluated pedestrian also gets ``ped_misses.py``'s outcome (found, a
misplaced box, no box) at every score above ``detection_ap.LOW``, so the table says how many of
the misses the pixels would not have evaluated.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks" / "results" / "camera_v5"))
from amot_cli.synth import RENDER_VERSION  # noqa: E402
from amot_cli.synth.render import draw_order, pedestrian_shapes  # noqa: E402
from benchmarks.detection_ap import LOW, evaluated, scene_frames  # noqa: E402
from ped_misses import CELL_PX, PEDESTRIAN, outcome  # noqa: E402

SHIFT = 4  # OpenCV fixed-point bits: coordinates in 1/16 px


def _paint(canvas: NDArray[np.int32], poly: NDArray[np.float64], upright: bool, label: int,
           zoom: float, shadow: bool) -> None:
    """Paint one object's body (and first its shadow, as label 0) into an int32 label canvas."""
    if upright:
        p = pedestrian_shapes(poly)
        if shadow:
            cv2.ellipse(canvas, *p["shadow"], 0, 0, 360, 0, -1, cv2.LINE_8, SHIFT)
        for part in ("legs", "torso"):
            cv2.rectangle(canvas, *p[part], label, -1, cv2.LINE_8, SHIFT)
        cv2.circle(canvas, *p["head"], label, -1, cv2.LINE_8, SHIFT)
        return
    if shadow:
        cv2.fillConvexPoly(canvas, np.round((poly + 2.5 * zoom) * 16).astype(np.int32), 0, cv2.LINE_8, SHIFT)
    cv2.fillConvexPoly(canvas, np.round(poly * 16).astype(np.int32), label, cv2.LINE_8, SHIFT)


def pixel_visibility(scene, polys: NDArray[np.float64], upright: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(N,) share of each agent's body pixels the frame shows (NaN: not drawn, or no pixel).
    scene: the ``SyntheticScene`` just advanced; polys (N, 4, 2), upright (N,): its
    ``frame_polygons``."""
    w, h = scene.size
    m = scene._prev_matrix
    zoom = float(np.hypot(m[0, 0], m[1, 0]))
    labels = np.zeros((h, w), np.int32)
    order = draw_order(polys, upright, (w, h))
    for i in order:
        _paint(labels, polys[i], bool(upright[i]), i + 1, zoom, shadow=True)
    occ = scene.occluders
    for x1, y1, x2, y2 in occ.bridges_xyxy:
        corners = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]]) @ m[:, :2].T + m[:, 2]
        cv2.fillConvexPoly(labels, np.round(corners * 16).astype(np.int32), -1, cv2.LINE_8, SHIFT)
    if len(occ.trees_xyr):
        centres = occ.trees_xyr[:, :2] @ m[:, :2].T + m[:, 2]
        for (cx, cy), r in zip(centres, occ.trees_xyr[:, 2] * zoom):
            if -r < cx < w + r and -r < cy < h + r:
                cv2.circle(labels, (int(cx * 16), int(cy * 16)), int(r * 16), -1, -1, cv2.LINE_8, SHIFT)
    shown = np.bincount(labels[labels > 0].ravel(), minlength=len(polys) + 1)[1:]
    vis = np.full(len(polys), np.nan)
    for i in order:
        lo = np.floor(polys[i].min(0)) - 2
        hi = np.ceil(polys[i].max(0)) + 2
        alone = np.zeros((int(hi[1] - lo[1]), int(hi[0] - lo[0])), np.int32)
        _paint(alone, polys[i] - lo, bool(upright[i]), 1, zoom, shadow=False)
        if alone.any():
            vis[i] = shown[i] / alone.sum()
    return vis


def measure(preset: str, seed: int, num_seqs: int, frames: int, det) -> dict[str, float]:
    rows = []   # (points rule, pixels, outcome)
    min_vis = None
    for image, f, scene, _ in scene_frames(preset, seed, num_seqs, frames):
        min_vis = scene.cfg.min_visibility
        polys, upright = scene.frame_polygons()
        index = {int(t): j for j, t in enumerate(scene.traffic.ids)}
        pixels = pixel_visibility(scene, polys, upright)[[index[int(t)] for t in f.ids]]
        results = None
        if det is not None:
            tensor, lb = det.preprocess(image)
            d, _ = det.decode(det.run(tensor), lb, image.shape[:2])
            keep, g, gt = evaluated(d.boxes_xyxy, f)
            peds = d.boxes_xyxy[keep][d.classes[keep] == PEDESTRIAN]
            results = {i: outcome(gt[j], peds, CELL_PX / lb.ratio) for j, i in enumerate(np.flatnonzero(g))}
        else:
            _, g, _ = evaluated(np.zeros((0, 4)), f)
        for i in np.flatnonzero(g & (f.classes == PEDESTRIAN)):
            rows.append((float(f.visibility[i]), float(pixels[i]), results[i] if results else ""))
    v = np.array([r[0] for r in rows])
    p = np.array([r[1] for r in rows])
    part = (v > 0) & (v < 0.99) & ~np.isnan(p)
    missed = np.array([r[2] not in ("", "found") for r in rows])
    ev = v >= min_vis
    return {"pedestrian-frames": len(rows), "evaluated": int(ev.sum()), "partly hidden": int(part.sum()),
            "mean abs": float(np.abs(p[part] - v[part]).mean()),
            "p5": float(np.percentile(p[part] - v[part], 5)), "p95": float(np.percentile(p[part] - v[part], 95)),
            "evaluated, pixels below": int((ev & (p < min_vis)).sum()),
            "not evaluated, pixels above": int((~ev & (p >= min_vis)).sum()),
            "missed": int((ev & missed).sum()), "missed, pixels below": int((ev & missed & (p < min_vis)).sum()),
            "min_visibility": min_vis}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="a contract ONNX model: cross the misses with the pixels")
    ap.add_argument("sets", nargs="*", default=["hard:6000:3:80", "hard:8000:3:80", "uav:20000:20:30"])
    args = ap.parse_args()
    det = None
    if args.model:
        from amot_cli.detect.onnx_model import OnnxDetector
        det = OnnxDetector(str(args.model), threads=2, min_score=LOW)
    print(f"Pedestrian visibility, renderer version {RENDER_VERSION}: the 25-point rule (the ground truth) against "
          "the share of the figure's pixels the frame shows. Partly hidden: 0 < rule < 0.99; the error is pixels "
          "minus rule. Flips: at the preset's min_visibility, the evaluation's threshold."
          + (f" Misses: `{args.model.name}`, no pedestrian box with IoU >= 0.5 at any score above {LOW}." if det else "")
          + "\n")
    cols = ["pedestrian-frames", "evaluated", "partly hidden", "mean abs", "p5", "p95", "evaluated, pixels below",
            "not evaluated, pixels above"] + (["missed", "missed, pixels below"] if det else [])
    print("| set | " + " | ".join(c.replace("p5", "error p5").replace("p95", "error p95")
                                  .replace("mean abs", "mean abs error") for c in cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for spec in args.sets:
        preset, seed, num_seqs, frames = spec.split(":")
        r = measure(preset, int(seed), int(num_seqs), int(frames), det)
        cells = [f"{r[c]:+.3f}" if c in ("p5", "p95") else f"{r[c]:.3f}" if c == "mean abs" else str(r[c])
                 for c in cols]
        print(f"| `{preset}` {seed} x {num_seqs} x {frames} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
