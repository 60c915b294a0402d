"""Record script (2026-12-24): how much of each vehicle is painted over by later-drawn vehicles,
and the bundled model's class decision by that share, on held-out synthetic sets.

    python benchmarks/results/visibility_v3/cover_by_class.py > benchmarks/results/visibility_v3/cover_by_class.txt

Samples: the vehicles that renderer version 2's ground truth evaluated (outside ignored regions,
at least the preset's min_visibility visible counting only trees and bridges, centre cell one
cell inside the stride-4 map: ``class_probe.vehicle_samples``'s rule under the old visibility).
Per sample: the share of its 25 body points under an object drawn after it
(``SyntheticScene.hidden_body_points``), and the head's decision among car / van / truck / bus
(``class_probe.head_decision``, the fp32 ONNX's scores). Version 3's visibility counts both.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO))

from amot_cli.detect.model_meta import VISDRONE_NAME  # noqa: E402
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from benchmarks.detection_ap import evaluated, scene_frames  # noqa: E402
from amot_cli.synth.scene import inside_share  # noqa: E402
from export.class_probe import VEHICLE_NAMES, cells_3x3, head_decision  # noqa: E402

SETS = (("hard", 3000, 10, 40), ("hard", 12000, 10, 40), ("uav", 11000, 3, 80), ("uav", 12000, 3, 80))
BINS = ((0.0, 0.0), (0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))   # (lo, hi]; the first: exactly 0


def rows_of(det: OnnxDetector, spec):
    classes = list(det.meta.classes)
    vehicle = {VISDRONE_NAME[c]: c for c in det.meta.category_ids}
    wanted = {vehicle[n]: i for i, n in enumerate(VEHICLE_NAMES)}
    hh, ww = det.input_hw[0] // 4, det.input_hw[1] // 4
    for image, f, scene, _ in scene_frames(*spec):
        polys, upright = scene.frame_polygons()
        static, over = scene.hidden_body_points(polys, upright)
        index = {int(i): j for j, i in enumerate(scene.traffic.ids)}
        tensor, lb = det.preprocess(image)
        _, g, gt_xyxy = evaluated(np.zeros((0, 4)), f)
        agents = np.array([index[int(i)] for i in f.ids[g]], np.int64)
        if not len(agents):
            continue
        old_vis = (1.0 - static[agents].mean(1)) * inside_share(polys[agents], scene.size)
        cells = np.floor(((gt_xyxy[:, :2] + gt_xyxy[:, 2:]) / 2.0 * lb.ratio + (lb.pad_x, lb.pad_y)) / 4.0).astype(int)
        keep = ((old_vis >= scene.cfg.min_visibility) & np.isin(f.classes[g], list(wanted))
                & (cells[:, 0] >= 1) & (cells[:, 0] < ww - 1) & (cells[:, 1] >= 1) & (cells[:, 1] < hh - 1))
        if not keep.any():
            continue
        hm = det.run(tensor)["hm"][0]
        logits = cells_3x3(hm, cells[keep]).reshape(int(keep.sum()), -1)
        labels = np.array([wanted[int(c)] for c in f.classes[g][keep]])
        yield from zip(labels, head_decision(logits, classes), over[agents[keep]].mean(1),
                       f.visibility[g][keep] >= scene.cfg.min_visibility)


def main() -> None:
    det = OnnxDetector(REPO / "models" / "amot-synth-s.onnx", threads=2)
    print(__doc__.split("\n\n")[0])
    for spec in SETS:
        table = np.array(list(rows_of(det, spec)), np.float64)
        y, pred, cover, still = table[:, 0].astype(int), table[:, 1].astype(int), table[:, 2], table[:, 3] > 0
        print(f"\n{':'.join(map(str, spec))}: samples, recall; share of the body painted over -> samples / recall")
        for i, name in enumerate(VEHICLE_NAMES):
            m = y == i
            if not m.any():
                continue
            cells = []
            for lo, hi in BINS:
                b = m & ((cover == 0) if hi == 0 else (cover > lo) & (cover <= hi))
                cells.append(f"{'0' if hi == 0 else f'({lo:g}, {hi:g}]'}: {b.sum()} / "
                             + (f"{(pred[b] == i).mean():.3f}" if b.any() else "-"))
            wrong = m & (pred != i)
            print(f"  {name:5s} {m.sum():5d}, {(pred[m] == i).mean():.3f} | " + " | ".join(cells)
                  + f" | errors on covered bodies: {(wrong & (cover > 0)).sum()} of {wrong.sum()}"
                  + f" | version 3 evaluates {still[m].sum()}, recall there {(pred[m & still] == i).mean():.3f}")


if __name__ == "__main__":
    main()
