"""What renderer version 6 changed in the ground truth: pedestrians' visibility under trees and
bridges, tested on the drawn upright figure instead of on its ground point (version 5's rule).

    python benchmarks/results/render_v6/visibility_change.py [PRESET:SEED:NUM_SEQS:FRAMES ...] > visibility_change.md

The sets are the scenes of ``amot synth --preset PRESET --seed SEED --num-seqs NUM_SEQS`` (those
of ``benchmarks/detection_ap.py``). For every object of every frame (no drawing: ``render=False`` gives the same ground truth), the
version-6 visibility the scene reports and the version-5 one recomputed here with the old rule
(the 5 x 5 body points of a pedestrian collapsed onto its ground footprint line, tested against
the world's occluders; the drawn-over test is the same in both). Counts: objects whose visibility
changed, and pedestrians evaluated (visibility >= the preset's ``min_visibility``) under each rule.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from amot_cli.synth import SyntheticScene, get_preset  # noqa: E402
from amot_cli.synth.render import BODY_GRID, draw_order, drawn_over  # noqa: E402
from amot_cli.synth.scene import inside_share  # noqa: E402
from amot_cli.synth.writer import sequence_seed  # noqa: E402

PEDESTRIAN = 1  # VisDrone class id


def version5_visibility(scene: SyntheticScene) -> np.ndarray:
    """(N,) visibility of every agent by version 5's rule, for the frame last returned."""
    tr = scene.traffic
    polys, upright = scene.frame_polygons()
    gx, gy = np.meshgrid(BODY_GRID / 2, BODY_GRID / 2)
    cos, sin = np.cos(tr.heading)[:, None], np.sin(tr.heading)[:, None]
    lx, ly = gx.ravel()[None] * tr.size_px[:, 0:1], gy.ravel()[None] * tr.size_px[:, 1:2]
    ly = np.where(upright[:, None], 0.0, ly)  # pedestrians: the ground footprint line
    pts = np.stack([tr.pos[:, 0:1] + lx * cos - ly * sin, tr.pos[:, 1:2] + lx * sin + ly * cos], -1)
    over = drawn_over(polys, draw_order(polys, upright, scene.size))   # the same in both versions
    return (1.0 - (scene.occluders.covered(pts) | over).mean(1)) * inside_share(polys, scene.size)


def compare(preset: str, seed: int, num_seqs: int, frames: int) -> dict[str, int]:
    c = dict.fromkeys(("vehicles", "vehicles changed", "pedestrians", "pedestrians changed",
                       "evaluated v5", "evaluated v6", "newly hidden", "newly visible"), 0)
    cfg = get_preset(preset)
    for k in range(num_seqs):
        scene = SyntheticScene(cfg, sequence_seed(seed, k))   # the scenes of `amot synth --seed SEED`
        for _ in range(frames):
            f = scene.next_frame(render=False)
            index = {int(i): j for j, i in enumerate(scene.traffic.ids)}
            old = version5_visibility(scene)[[index[int(i)] for i in f.ids]]
            ped = f.classes == PEDESTRIAN
            changed = np.abs(old - f.visibility) > 1e-6
            ev5, ev6 = old >= cfg.min_visibility, f.visibility >= cfg.min_visibility
            c["vehicles"] += int((~ped).sum())
            c["vehicles changed"] += int((changed & ~ped).sum())
            c["pedestrians"] += int(ped.sum())
            c["pedestrians changed"] += int((changed & ped).sum())
            c["evaluated v5"] += int((ev5 & ped).sum())
            c["evaluated v6"] += int((ev6 & ped).sum())
            c["newly hidden"] += int((ev5 & ~ev6 & ped).sum())
            c["newly visible"] += int((~ev5 & ev6 & ped).sum())
    return c


def main(specs: list[str]) -> None:
    print("Object-frames of each set (all objects in the image, ignored regions included); "
          "pedestrians evaluated = visibility >= the preset's min_visibility.\n")
    keys = None
    for spec in specs:
        preset, seed, n, f = spec.split(":")
        c = compare(preset, int(seed), int(n), int(f))
        if keys is None:
            keys = list(c)
            print("| set | " + " | ".join(keys) + " |")
            print("|---" * (len(keys) + 1) + "|")
        print(f"| `{preset}` {seed} x {n} x {f} | " + " | ".join(str(c[k]) for k in keys) + " |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="*", default=["hard:3000:10:40", "hard:8000:3:80", "hard:12000:10:40",
                                                "hard:6000:3:80", "uav:1000:10:60", "uav:20000:20:30",
                                                "uav:11000:3:80", "uav:12000:10:40"])
    main(ap.parse_args().sets)
