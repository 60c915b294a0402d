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
from benchmarks.detection_ap import LOW  # noqa: E402
from ped_misses import MODEL, pedestrian_outcomes  # noqa: E402


def main(specs: list[str]) -> None:
    det = OnnxDetector(str(MODEL), threads=2, min_score=LOW)
    print("| set | standing, of the found | standing, of the missed | missed |")
    print("|---|---|---|---|")
    for spec in specs:
        preset, seed, num_seqs, frames = spec.split(":")
        counts = np.zeros((2, 2), int)   # [missed][standing]
        for f, scene, i, result in pedestrian_outcomes(preset, int(seed), int(num_seqs), int(frames), det):
            row = int(np.flatnonzero(scene.traffic.ids == f.ids[i])[0])
            counts[int(result != "found"), int(scene.traffic.cur_speed[row] == 0)] += 1
        found, missed = counts[0], counts[1]
        print(f"| `{spec}` | {found[1] / found.sum():.3f} | {missed[1] / missed.sum():.3f} | {missed.sum()} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["hard:8000:3:80", "hard:12000:10:40"])
