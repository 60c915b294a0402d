"""Record script (2026-12-24): the head's car/van decision (as ``export.class_probe``'s "head" row:
the highest ``hm`` score among the vehicle classes over the 3x3 cells at the object's centre;
the ONNX file's sigmoid scores order as the logits do) per object look: body colour and roof marking, which only the scene's traffic state knows.
Also each van's own recall over its frames (how concentrated the errors are).

    python benchmarks/results/class_probe/car_van_by_look.py > benchmarks/results/class_probe/car_van_by_look.txt
"""
from __future__ import annotations

import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.synth.world import MARKINGS_BGR, PALETTE_BGR  # noqa: E402
from benchmarks.detection_ap import evaluated, scene_frames  # noqa: E402

SETS = [("hard", 3000, 10, 40), ("hard", 12000, 10, 40), ("uav", 11000, 3, 80), ("uav", 12000, 3, 80)]
CAR, VAN = 4, 5
COLOURS = ("white", "silver", "black", "red", "blue", "orange", "green", "cyan", "purple", "grey")
DARK, WHITE = 7, 8   # MARKINGS_BGR rows: (20, 20, 20) and (250, 250, 250)


def main() -> None:
    path = Path("models/amot-synth-s.onnx")
    det = OnnxDetector(path, threads=2)
    assert len(PALETTE_BGR) == len(COLOURS) and MARKINGS_BGR[DARK].max() < 30 and MARKINGS_BGR[WHITE].min() > 240
    total, right = Counter(), Counter()
    per_van: dict[tuple, list[bool]] = defaultdict(list)
    for preset, seed, num_seqs, frames in SETS:
        for image, f, scene, k in scene_frames(preset, seed, num_seqs, frames):
            tensor, lb = det.preprocess(image)
            hm = det.run(tensor)["hm"][0]  # (K, H/4, W/4) scores
            _, g, xy = evaluated(np.zeros((0, 4)), f)
            tr = scene.traffic
            agent = {int(v): i for i, v in enumerate(tr.ids)}
            for j in np.flatnonzero((f.visibility[g] >= scene.cfg.min_visibility) & np.isin(f.classes[g], [CAR, VAN])):
                cx, cy = (((xy[j, :2] + xy[j, 2:]) / 2 * lb.ratio + (lb.pad_x, lb.pad_y)) // 4).astype(int)
                if not (1 <= cx < hm.shape[2] - 1 and 1 <= cy < hm.shape[1] - 1):
                    continue
                vehicle_scores = hm[1:5, cy - 1:cy + 2, cx - 1:cx + 2].reshape(4, 9).max(axis=1)
                cls, a = int(f.classes[g][j]), agent[int(f.ids[g][j])]
                ok = int(vehicle_scores.argmax()) == (0 if cls == CAR else 1)
                mk = int(tr.marking[a])
                marking = "none" if mk < 0 else "dark" if mk == DARK else "white" if mk == WHITE else "coloured"
                colour = COLOURS[int(np.abs(PALETTE_BGR - tr.colour[a]).sum(axis=1).argmin())]
                for key in ((cls, "all"), (cls, "marking " + marking), (cls, "body " + colour)):
                    total[key] += 1
                    right[key] += ok
                if cls == VAN:
                    per_van[(preset, seed, k, int(f.ids[g][j]))].append(ok)
    print("class | look | samples | recall of the head's decision")
    for key in sorted(total, key=lambda t: (t[0], t[1] != "all", t[1])):
        print(f"{'car' if key[0] == CAR else 'van'} | {key[1]} | {total[key]} | {right[key] / total[key]:.3f}")
    recall = np.array([np.mean(v) for v in per_van.values()])
    frames = np.array([len(v) for v in per_van.values()])
    errors = frames * (1 - recall)
    worst = np.argsort(recall)[:max(1, len(recall) // 5)]
    print(f"\n{len(recall)} distinct vans, {frames.sum()} samples; per-van recall quantiles 10/25/50/75/90 %: "
          + " / ".join(f"{q:.2f}" for q in np.quantile(recall, [0.1, 0.25, 0.5, 0.75, 0.9])))
    print(f"vans called car in more than half their frames: {(recall < 0.5).sum()}; "
          f"share of all van errors on the worst fifth of vans: {errors[worst].sum() / errors.sum():.2f}")


if __name__ == "__main__":
    main()
