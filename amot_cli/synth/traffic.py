"""Agents of the synthetic world: spawning, lane following, turns, stops, car following.

Vehicles drive on the right-hand lanes of the road grid, pedestrians walk on the sidewalks;
both turn at intersections. Units: world px and frames.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.presets import SceneConfig
from amot_cli.synth.world import (DIRS, MARKINGS_BGR, PALETTE_BGR, PEDESTRIAN, PEDESTRIAN_SIZE_M,
                                  VEHICLE_TYPES, RoadGrid, pick_road)


class Traffic:
    """All moving (and parked) agents of one sequence, stepped once per frame."""

    def __init__(self, world_wh: tuple[int, int], roads: RoadGrid, cfg: SceneConfig, fps: float,
                 rng: np.random.Generator, parking_xyxy: NDArray[np.float64]) -> None:
        self.world_wh, self.roads, self.cfg, self.fps, self.rng = world_wh, roads, cfg, fps, rng
        self.next_id = 1
        self.palette = PALETTE_BGR[: max(1, cfg.num_body_colours)]
        n = cfg.num_vehicles + cfg.num_pedestrians
        self.ids = np.zeros(n, np.int64)
        self.classes = np.zeros(n, np.int64)
        self.pos = np.zeros((n, 2))
        self.dir_idx = np.zeros(n, np.int64)
        self.lane_off = np.zeros(n)          # signed offset of the agent's lane from road centre
        self.speed = np.zeros(n)
        self.cur_speed = np.zeros(n)
        self.stop_left = np.zeros(n, np.int64)
        self.heading = np.zeros(n)
        self.size_px = np.zeros((n, 2))
        self.colour = np.zeros((n, 3))
        self.marking = np.full(n, -1, np.int64)
        self.marking_pos = np.zeros(n)
        self.static = np.zeros(n, bool)
        for i in range(n):
            self._spawn(i, pedestrian=i >= cfg.num_vehicles, anywhere=True)
        self._add_parked(parking_xyxy)

    # ------------------------------------------------------------------ spawning
    def _spawn(self, i: int, pedestrian: bool, anywhere: bool) -> None:
        cfg, rng, roads = self.cfg, self.rng, self.roads
        w, h = self.world_wh
        centre, lanes, horizontal = pick_road(roads, rng)
        forward = bool(rng.integers(2))
        offsets = roads.lane_offsets(lanes, pedestrian)
        off = float(rng.choice(offsets))
        # driving on the right: +x (E) uses +y side; +y (S) uses -x side
        if horizontal:
            d = 0 if forward else 1
            lane = centre + (off if forward else -off)
            length = w
        else:
            d = 2 if forward else 3
            lane = centre + (-off if forward else off)
            length = h
        along = rng.uniform(0, length) if anywhere else (0.0 if forward else float(length))
        self.pos[i] = (along, lane) if horizontal else (lane, along)
        self.lane_off[i] = lane
        self.dir_idx[i] = d
        self.ids[i] = self.next_id
        self.next_id += 1
        ppm, per_frame = cfg.px_per_m, cfg.px_per_m / self.fps
        if pedestrian:
            self.classes[i] = PEDESTRIAN
            self.speed[i] = rng.uniform(*cfg.pedestrian_speed_m_s) * per_frame
            self.size_px[i] = np.array(PEDESTRIAN_SIZE_M) * ppm * rng.uniform(0.9, 1.1)
        else:
            cats = list(VEHICLE_TYPES)
            share = np.array(cfg.vehicle_shares if cfg.vehicle_shares is not None
                             else [VEHICLE_TYPES[c][2] for c in cats], np.float64)
            cat = int(rng.choice(cats, p=share / share.sum()))
            self.classes[i] = cat
            length_m, width_m, _ = VEHICLE_TYPES[cat]
            self.speed[i] = rng.uniform(*cfg.vehicle_speed_m_s) * per_frame * (0.7 if cat in (6, 9) else 1.0)
            self.size_px[i] = np.array([length_m, width_m]) * ppm * rng.uniform(0.92, 1.08)
        self.cur_speed[i] = self.speed[i]
        self.stop_left[i] = 0
        self.heading[i] = np.arctan2(DIRS[d, 1], DIRS[d, 0])
        weights = 1.0 / (1.0 + np.arange(len(self.palette)))  # common colours dominate
        base = self.palette[rng.choice(len(self.palette), p=weights / weights.sum())]
        self.colour[i] = np.clip(base + rng.normal(0, 6, 3), 0, 255)
        self.marking[i] = int(rng.integers(len(MARKINGS_BGR))) if rng.random() < cfg.marking_prob else -1
        self.marking_pos[i] = rng.uniform(-0.35, 0.35)

    def _add_parked(self, parking_xyxy: NDArray[np.float64]) -> None:
        """Rows of parked cars filling each parking lot (static, annotated as targets)."""
        ppm = self.cfg.px_per_m
        for x1, y1, x2, y2 in parking_xyxy:
            xs = np.arange(x1 + 1.5 * ppm, x2 - 1.5 * ppm, 3.0 * ppm)
            ys = np.arange(y1 + 3 * ppm, y2 - 3 * ppm, 6.0 * ppm)
            for y in ys:
                for x in xs:
                    if self.rng.random() < 0.25:
                        continue
                    self._append_static(x, y)

    def _append_static(self, x: float, y: float) -> None:
        i = len(self.ids)
        arrays = ("ids", "classes", "pos", "dir_idx", "lane_off", "speed", "cur_speed",
                  "stop_left", "heading", "size_px", "colour", "marking", "marking_pos", "static")
        for name in arrays:
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.zeros((1,) + a.shape[1:], a.dtype)]))
        self._spawn(i, pedestrian=False, anywhere=True)
        self.classes[i] = 4
        self.size_px[i] = np.array([4.5, 1.9]) * self.cfg.px_per_m * self.rng.uniform(0.95, 1.05)
        self.pos[i] = (x, y)
        self.heading[i] = np.pi / 2 + (np.pi if self.rng.random() < 0.5 else 0.0)
        self.speed[i] = self.cur_speed[i] = 0.0
        self.static[i] = True

    # ------------------------------------------------------------------ motion
    def step(self) -> None:
        """Advance every moving agent by one frame."""
        cfg, rng = self.cfg, self.rng
        moving = ~self.static
        vehicles = moving & (self.classes != PEDESTRIAN)
        # start / continue stops
        starts = vehicles & (self.stop_left == 0) & (rng.random(len(self.ids)) < cfg.stop_prob_per_s / self.fps)
        lo, hi = (int(v * self.fps) for v in cfg.stop_duration_s)
        self.stop_left[starts] = rng.integers(lo, hi + 1, int(starts.sum()))
        target = np.where(self.stop_left > 0, 0.0, self.speed)
        target = np.minimum(target, self._follow_limit())
        accel = np.where(self.classes == PEDESTRIAN, 0.5, 0.12) * self.cfg.px_per_m / self.fps
        self.cur_speed += np.clip(target - self.cur_speed, -2 * accel, accel)
        self.cur_speed = np.maximum(self.cur_speed, 0.0)
        self.stop_left = np.maximum(self.stop_left - 1, 0)
        old = self.pos.copy()
        self.pos[moving] += DIRS[self.dir_idx[moving]] * self.cur_speed[moving, None]
        for i in np.flatnonzero(moving):
            self._maybe_turn(i, old[i])
        # smoothed heading for rendering (turns take a few frames)
        target_heading = np.arctan2(DIRS[self.dir_idx, 1], DIRS[self.dir_idx, 0])
        delta = (target_heading - self.heading + np.pi) % (2 * np.pi) - np.pi
        self.heading = np.where(moving, self.heading + 0.25 * delta, self.heading)
        w, h = self.world_wh
        gone = moving & ((self.pos[:, 0] < -50) | (self.pos[:, 0] > w + 50)
                         | (self.pos[:, 1] < -50) | (self.pos[:, 1] > h + 50))
        for i in np.flatnonzero(gone):
            self._spawn(i, pedestrian=self.classes[i] == PEDESTRIAN, anywhere=False)

    def _follow_limit(self) -> NDArray[np.float64]:
        """Speed cap (px/frame) that keeps each agent a safe gap behind the one ahead in its lane."""
        n = len(self.ids)
        axis = np.where(self.dir_idx < 2, 0, 1)
        sign = np.where(self.dir_idx % 2 == 0, 1.0, -1.0)
        along = self.pos[np.arange(n), axis] * sign
        lateral = self.pos[np.arange(n), 1 - axis]
        same_lane = ((self.dir_idx[:, None] == self.dir_idx[None, :])
                     & (np.abs(lateral[:, None] - lateral[None, :]) < self.roads.lane_px * 0.4))
        gap = along[None, :] - along[:, None]  # [i, j] distance from i forward to j
        need = 0.5 * (self.size_px[:, None, 0] + self.size_px[None, :, 0]) + self.cfg.px_per_m * 1.5
        ahead = same_lane & (gap > 0) & ~np.eye(n, dtype=bool) & (self.classes[:, None] != PEDESTRIAN)
        free = np.where(ahead, gap - need, np.inf).min(axis=1)
        return np.clip(free * 0.5, 0.0, None)

    def _maybe_turn(self, i: int, old_xy: NDArray[np.float64]) -> None:
        """Turn at an intersection whose target-lane line the agent crossed this frame."""
        d = int(self.dir_idx[i])
        horizontal = d < 2
        crossing = self.roads.v_roads if horizontal else self.roads.h_roads
        pedestrian = self.classes[i] == PEDESTRIAN
        axis = 0 if horizontal else 1
        a0, a1 = old_xy[axis], self.pos[i, axis]
        for centre, lanes in crossing:
            if abs(a1 - centre) > self.roads.half_width(lanes) + self.roads.sidewalk_px:
                continue
            for new_d in ((2, 3) if horizontal else (0, 1)):
                off = float(self.rng.choice(self.roads.lane_offsets(lanes, pedestrian)))
                forward = new_d in (0, 2)
                # new lane line, by the driving-on-the-right rule used in _spawn
                line = centre + ((-off if forward else off) if horizontal else (off if forward else -off))
                if min(a0, a1) < line <= max(a0, a1) and self.rng.random() < self.cfg.turn_prob / 2:
                    self.pos[i, axis] = line
                    self.dir_idx[i] = new_d
                    return
