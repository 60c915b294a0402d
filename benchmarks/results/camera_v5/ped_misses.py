"""Where the pedestrian AP50 of the small ones goes: the pedestrians that no box finds at any score.

    python benchmarks/results/camera_v5/ped_misses.py [--model M] [PRESET:SEED:NUM_SEQS:FRAMES ...] > ped_misses.md

For each evaluated pedestrian (the rules of ``benchmarks/detection_ap.py``: visibility >= the
preset's ``min_visibility``, outside ignored regions) of a model's decoded frames (default: the
bundled int8 file; sets: `hard` 8000 x 3 x 80, 3000 x 10 x 40, 12000 x 10 x 40),
with every detection above ``detection_ap.LOW`` (the AP's ceiling): found (a pedestrian box with
IoU >= 0.5), or missed with a pedestrian box whose centre lies within one stride-4 cell (a
misplaced box), or missed with none there. A missed object also counts whether another
ground-truth pedestrian stands within 1.5 cells (a peak its neighbour's 3x3 max-pool could have
suppressed) and whether it is partly hidden (visibility < 0.99). Sizes are sqrt(w h) in
network-input px, as in ``detection_ap.py``'s size table.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.metrics.detection import iou_xyxy  # noqa: E402
from amot_cli.synth import RENDER_VERSION  # noqa: E402
from benchmarks.detection_ap import LOW, evaluated, input_side_px, load_frames, scene_frames  # noqa: E402

MODEL = Path(__file__).resolve().parents[3] / "models" / "amot-synth-s-int8.onnx"
PEDESTRIAN = 1  # VisDrone class id
CELL_PX = 4.0  # network-input px per stride-4 cell
SMALL_PX = 8.0  # two cells: COCO's size-range rule in detection_ap.py
OUTCOMES = ("found", "misplaced box", "no box")


def outcome(gt_xyxy, ped_xyxy, cell_img_px: float) -> str:
    """found | misplaced box | no box for one ground-truth box (4,) against pedestrian boxes (N, 4),
    both image px; cell_img_px = one stride-4 cell in image px."""
    if not len(ped_xyxy):
        return "no box"
    if iou_xyxy(gt_xyxy[None], ped_xyxy)[0].max() >= 0.5:
        return "found"
    centre = (gt_xyxy[:2] + gt_xyxy[2:]) / 2
    dist = np.hypot(*(((ped_xyxy[:, :2] + ped_xyxy[:, 2:]) / 2) - centre).T) / cell_img_px
    return "misplaced box" if dist.min() <= 1.0 else "no box"


def pedestrian_outcomes(preset: str, seed: int, num_seqs: int, frames: int, det: OnnxDetector):
    """(``SynthFrame``, its ``SyntheticScene``, the pedestrian's index in the frame's objects,
    ``outcome``) for each evaluated pedestrian (visibility >= the preset's ``min_visibility``,
    outside ignored regions) of the set, with every detection above ``LOW``."""
    for image, f, scene, _ in scene_frames(preset, seed, num_seqs, frames):
        tensor, lb = det.preprocess(image)
        d, _ = det.decode(det.run(tensor), lb, image.shape[:2])
        keep, g, gt = evaluated(d.boxes_xyxy, f)
        peds = d.boxes_xyxy[keep][d.classes[keep] == PEDESTRIAN]
        for j, i in enumerate(np.flatnonzero(g)):
            if f.classes[i] == PEDESTRIAN and f.visibility[i] >= scene.cfg.min_visibility:
                yield f, scene, i, outcome(gt[j], peds, CELL_PX / lb.ratio)


def count(preset: str, seed: int, num_seqs: int, frames: int, det: OnnxDetector
          ) -> tuple[Counter, dict[tuple[str, str], Counter]]:
    """(size 'small' | 'large', outcome[, 'neighbour' | 'hidden']) -> pedestrians; (size, 'hidden')
    counts every evaluated one that is partly hidden. And (size, outcome) -> frames per distinct
    pedestrian (sequence, id) for the two miss outcomes: consecutive frames of one object are
    not independent misses."""
    counts: Counter = Counter()
    objects: dict[tuple[str, str], Counter] = {}
    for image, f, min_vis, seq in load_frames(preset, seed, num_seqs, frames):
        tensor, lb = det.preprocess(image)
        d, _ = det.decode(det.run(tensor), lb, image.shape[:2])
        keep, g, gt = evaluated(d.boxes_xyxy, f)
        classes, visibility = f.classes[g], f.visibility[g]
        peds = d.boxes_xyxy[keep][d.classes[keep] == PEDESTRIAN]
        ped_centres = (gt[classes == PEDESTRIAN, :2] + gt[classes == PEDESTRIAN, 2:]) / 2
        side_px, cell_img_px = input_side_px(gt, lb.ratio), CELL_PX / lb.ratio
        for i in np.flatnonzero((classes == PEDESTRIAN) & (visibility >= min_vis)):
            size = "small" if side_px[i] < SMALL_PX else "large"
            result = outcome(gt[i], peds, cell_img_px)
            counts[size, result] += 1
            counts[size, "hidden"] += int(visibility[i] < 0.99)
            if result != "found":
                centre = (gt[i, :2] + gt[i, 2:]) / 2
                near = np.hypot(*(ped_centres - centre).T) / cell_img_px
                counts[size, result, "neighbour"] += int(((near > 1e-6) & (near < 1.5)).any())
                counts[size, result, "hidden"] += int(visibility[i] < 0.99)
                objects.setdefault((size, result), Counter())[seq, int(f.ids[g][i])] += 1
    return counts, objects


def main(model: Path, specs: list[str]) -> None:
    det = OnnxDetector(str(model), threads=2, min_score=LOW)
    print(f"Pedestrians at any score above {LOW} (`{model.name}`, renderer version {RENDER_VERSION}); small = under "
          f"{SMALL_PX:g} input px. Missed ones: with another pedestrian within 1.5 cells / partly hidden. "
          "Distinct: how many different pedestrians the misses of a kind are, and the most frames "
          "one of them is missed in.\n")
    print("| set | size | pedestrians | found (IoU >= 0.5) | misplaced box (centre <= 1 cell) | no box | "
          "missed with a neighbour | missed, partly hidden | all, partly hidden | misplaced: distinct / "
          "most frames of one | no box: distinct / most frames of one |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in specs:
        preset, seed, num_seqs, frames = spec.split(":")
        c, objects = count(preset, int(seed), int(num_seqs), int(frames), det)
        for size in ("small", "large"):
            total = sum(c[size, o] for o in OUTCOMES)
            missed = total - c[size, "found"]
            share = [f"{c[size, o]} ({c[size, o] / max(total, 1):.3f})" for o in OUTCOMES]
            neighbour = sum(c[size, o, "neighbour"] for o in OUTCOMES[1:])
            hidden = sum(c[size, o, "hidden"] for o in OUTCOMES[1:])
            distinct = [objects.get((size, o), Counter()) for o in OUTCOMES[1:]]
            spread = [f"{len(d)} / {max(d.values(), default=0)}" for d in distinct]
            print(f"| `{preset}` {seed} x {num_seqs} x {frames} | {size} | {total} | {' | '.join(share)} | "
                  f"{neighbour} of {missed} | {hidden} of {missed} | {c[size, 'hidden']} of {total} | "
                  f"{' | '.join(spread)} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=MODEL)
    ap.add_argument("sets", nargs="*", default=["hard:8000:3:80", "hard:3000:10:40", "hard:12000:10:40"])
    args = ap.parse_args()
    main(args.model, args.sets)
