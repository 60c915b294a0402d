"""Are the missed pedestrians the ones standing still (waiting at a kerb, new in renderer version 7)?

    python benchmarks/results/render_v7/standing_misses.py hard:8000:3:80 hard:12000:10:40

For each set: the share of standing pedestrians (speed 0 in the traffic) among the evaluated
pedestrian-frames the bundled int8 model finds (a pedestrian box with IoU >= 0.5 at any score
above ``detection_ap.LOW``) and among those it misses.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks" / "results" / "camera_v5"))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from benchmarks.detection_ap import LOW, evaluated, scene_frames  # noqa: E402
from ped_misses import CELL_PX, MODEL, PEDESTRIAN, outcome  # noqa: E402


def main(specs: list[str]) -> None:
    det = OnnxDetector(str(MODEL), threads=2, min_score=LOW)
    print("| set | standing, of the found | standing, of the missed | missed |")
    print("|---|---|---|---|")
    for spec in specs:
        preset, seed, num_seqs, frames = spec.split(":")
        counts = np.zeros((2, 2), int)   # [missed][standing]
        for image, f, scene, _ in scene_frames(preset, int(seed), int(num_seqs), int(frames)):
            row = {int(t): j for j, t in enumerate(scene.traffic.ids)}
            tensor, lb = det.preprocess(image)
            d, _ = det.decode(det.run(tensor), lb, image.shape[:2])
            keep, g, gt = evaluated(d.boxes_xyxy, f)
            peds = d.boxes_xyxy[keep][d.classes[keep] == PEDESTRIAN]
            for j, i in enumerate(np.flatnonzero(g)):
                if f.classes[i] != PEDESTRIAN or f.visibility[i] < scene.cfg.min_visibility:
                    continue
                missed = outcome(gt[j], peds, CELL_PX / lb.ratio) != "found"
                counts[int(missed), int(scene.traffic.cur_speed[row[int(f.ids[i])]] == 0)] += 1
        found, missed = counts[0], counts[1]
        print(f"| `{spec}` | {found[1] / found.sum():.3f} | {missed[1] / missed.sum():.3f} | {missed.sum()} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["hard:8000:3:80", "hard:12000:10:40"])
