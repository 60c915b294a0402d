"""How the synthetic traffic moves: for the first sequence of each held-out set, over its first
300 frames, the share of vehicle-frames (moving or parked vehicles in the world) whose footprint
overlaps another vehicle's, the mean speed of the moving vehicles and the share of them standing;
and the share of pedestrian-frames whose ground point lies on a vehicle's footprint (walked
through by it, or walking through it: until renderer version 7 neither kind heeded the other),
the pedestrians' mean speed and the share of them standing.

    python benchmarks/results/traffic_v4/traffic_stats.py              # this checkout's renderer
    PYTHONPATH=OLD_CHECKOUT python .../traffic_stats.py                # another one (e.g. c8d7ab4)
"""
from __future__ import annotations

import cv2
import numpy as np

from amot_cli.synth import RENDER_VERSION, SyntheticScene, get_preset
from amot_cli.synth.world import PEDESTRIAN
from amot_cli.synth.writer import sequence_seed

SETS = [("hard", 3000), ("hard", 8000), ("hard", 12000), ("uav", 1000), ("uav", 11000), ("uav", 12000),
        ("uav", 20000)]


def overlapping(tr, veh: np.ndarray) -> int:
    """How many of the vehicles ``veh`` (indices) overlap another of them by at least 1 px^2."""
    radius = 0.5 * np.hypot(tr.size_px[veh, 0], tr.size_px[veh, 1])
    dist = np.linalg.norm(tr.pos[veh, None] - tr.pos[None, veh], axis=2)
    hit: set[int] = set()
    for a, b in np.argwhere(np.triu(dist < radius[:, None] + radius[None], 1)):
        rects = [((*tr.pos[k],), (*tr.size_px[k],), float(np.degrees(tr.heading[k]))) for k in (veh[a], veh[b])]
        kind, pts = cv2.rotatedRectangleIntersection(*rects)
        if kind != cv2.INTERSECT_NONE and pts is not None and cv2.contourArea(pts) >= 1.0:
            hit |= {int(a), int(b)}
    return len(hit)


def on_a_vehicle(tr, ped: np.ndarray, veh: np.ndarray) -> int:
    """How many of the pedestrians ``ped`` (indices) stand on the footprint of one of ``veh``."""
    if not len(ped) or not len(veh):
        return 0
    d = tr.pos[ped][:, None, :] - tr.pos[veh][None]
    cos, sin = np.cos(tr.heading[veh]), np.sin(tr.heading[veh])
    along, across = d[..., 0] * cos + d[..., 1] * sin, -d[..., 0] * sin + d[..., 1] * cos
    return int(((np.abs(along) < tr.size_px[veh, 0] / 2) & (np.abs(across) < tr.size_px[veh, 1] / 2)).any(1).sum())


def main() -> None:
    print(f"renderer version {RENDER_VERSION}; 300 frames of each set's first sequence\n")
    print("| set | vehicles overlapping another (share of vehicle-frames) | moving vehicles' mean speed, m/s | standing share | hard stops per 1000 moving-vehicle-frames | pedestrians on a vehicle (share of pedestrian-frames) | pedestrians' mean speed, m/s | standing share |")
    print("|---|---|---|---|---|---|---|---|")
    for preset, seed in SETS:
        cfg = get_preset(preset)
        scene = SyntheticScene(cfg, sequence_seed(seed, 0))
        tr = scene.traffic
        hit = total = 0
        speeds, standing = [], []
        hard_stops = moving_frames = 0
        on_vehicle = ped_total = 0
        ped_speeds, ped_standing = [], []
        prev_ids, prev_speed = tr.ids.copy(), tr.cur_speed.copy()
        for _ in range(300):
            scene.next_frame(render=False)
            veh = np.flatnonzero((tr.classes != PEDESTRIAN) & (tr.pos[:, 0] > -1e5))   # in the world
            hit, total = hit + overlapping(tr, veh), total + len(veh)
            ped = np.flatnonzero((tr.classes == PEDESTRIAN) & (tr.pos[:, 0] > -1e5))
            on_vehicle, ped_total = on_vehicle + on_a_vehicle(tr, ped, veh), ped_total + len(ped)
            ped_speeds.append(tr.cur_speed[ped].mean() * scene.fps / cfg.px_per_m)
            ped_standing.append((tr.cur_speed[ped] == 0).mean())
            moving = veh[~tr.static[veh]]
            speeds.append(tr.cur_speed[moving].mean() * scene.fps / cfg.px_per_m)
            standing.append((tr.cur_speed[moving] == 0).mean())
            same = moving[tr.ids[moving] == prev_ids[moving]]            # not respawned
            slowed = (prev_speed[same] - tr.cur_speed[same]) * scene.fps ** 2 / cfg.px_per_m
            hard_stops, moving_frames = hard_stops + int((slowed > 15).sum()), moving_frames + len(same)
            prev_ids, prev_speed = tr.ids.copy(), tr.cur_speed.copy()
        print(f"| `{preset}` {seed} | {hit / total:.3f} | {np.mean(speeds):.1f} | {np.mean(standing):.2f} | {1000 * hard_stops / moving_frames:.2f} | "
              f"{on_vehicle / ped_total:.4f} | {np.mean(ped_speeds):.2f} | {np.mean(ped_standing):.2f} |")


if __name__ == "__main__":
    main()
