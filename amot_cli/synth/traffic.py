"""Agents of the synthetic world: spawning, lane following, turns, stops, car following and
giving way at intersections.

Vehicles drive on the right-hand lanes of the road grid, pedestrians walk on the sidewalks;
both turn at intersections. An agent keeps a gap to the body ahead in its path that it can
still brake in, and never moves into it; a vehicle waits before an intersection that crossing
traffic is in or reaches first, and new or turning agents enter a lane at a speed they can stop
from. So vehicles seldom drive through each other, as they did before renderer version 4: 35-48 %
of the vehicle-frames on `hard` overlapped another vehicle, 13-24 % on `uav`, mostly queueing
into the one ahead or crossing an intersection; 0-2 % now, and a vehicle stops harder than it
can brake about once per 1000 moving-vehicle-frames
(benchmarks/results/traffic_v4/traffic_stats.py).

Vehicles and pedestrians heed each other (renderer version 7): each is a body in the other's
path; a pedestrian gives way at a crossing as a vehicle does, and a vehicle also waits before a
crossing whose carriageway a pedestrian walking across its road is on. Patience (an agent held
2 s stops heeding crossing bodies) runs out only for agents of one's own kind: no vehicle drives
through a pedestrian, and no pedestrian walks through a vehicle. Before, neither saw the other,
and 0.35-1.97 % of the pedestrian-frames stood on a vehicle's footprint, on a bus roof as drawn; now
0-0.13 %, the rear of a long vehicle swinging over a sidewalk corner as it turns. Units: world
px and frames. Who is ahead of whom and who gives way: ``right_of_way.py``.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.presets import SceneConfig
from amot_cli.synth.right_of_way import STOP_LINE_M, leaders, next_crossing
from amot_cli.synth.world import (DIRS, MARKINGS_BGR, PALETTE_BGR, PEDESTRIAN, PEDESTRIAN_SIZE_M,
                                  VEHICLE_TYPES, RoadGrid, pick_road)

#: acceleration in m/s per frame (vehicles, pedestrians); braking is twice it
_ACCEL_M_S_PER_FRAME = (0.12, 0.5)
#: the gap, m, an agent keeps behind the one ahead (vehicles, pedestrians); before a stop line:
#: right_of_way.STOP_LINE_M
_GAP_M = (1.5, 0.4)


def safe_speed(room_px: NDArray[np.float64], brake_px: NDArray[np.float64]) -> NDArray[np.float64]:
    """The highest speed (px/frame) from which braking by ``brake_px`` px/frame each frame stops
    within ``room_px`` (speed is updated before the move, so the frames cover v + (v - b) + ...,
    about v^2/(2b) + v/2); 0 where the room is negative. Arrays of one shape."""
    room = np.maximum(room_px, 0.0)
    return 0.5 * (np.sqrt(brake_px * brake_px + 8.0 * brake_px * room) - brake_px)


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
        self.held = np.zeros(n, np.int64)    # frames in a row a crossing body held the agent
        self.heading = np.zeros(n)
        self.size_px = np.zeros((n, 2))
        self.colour = np.zeros((n, 3))
        self.marking = np.full(n, -1, np.int64)
        self.marking_pos = np.zeros(n)
        self.static = np.zeros(n, bool)
        self.placed = np.zeros(n, bool)       # agents already put in the world (spawn checks these)
        for i in range(n):
            self._spawn(i, pedestrian=i >= cfg.num_vehicles, anywhere=True)
        self._add_parked(parking_xyxy)
        # the agents start at random speeds and gaps: slow each one to a speed it can stop from
        # behind the body ahead (one placed at 15 m/s 5 m behind a slow car would otherwise stop
        # within a frame at step's last resort); three passes let the slowing run down a queue
        for _ in range(3):
            self.cur_speed = np.minimum(self.cur_speed, self._follow(np.zeros(len(self.ids), bool))[0])

    # ------------------------------------------------------------------ spawning
    def _spawn(self, i: int, pedestrian: bool, anywhere: bool) -> None:
        self._set_identity(i, pedestrian)
        self._place(i, pedestrian, anywhere)

    def _set_identity(self, i: int, pedestrian: bool) -> None:
        """A new id, class, size, speed, colour and marking for agent ``i``."""
        cfg, rng = self.cfg, self.rng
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
        self.stop_left[i] = self.held[i] = 0
        weights = 1.0 / (1.0 + np.arange(len(self.palette)))  # common colours dominate
        base = self.palette[rng.choice(len(self.palette), p=weights / weights.sum())]
        self.colour[i] = np.clip(base + rng.normal(0, 6, 3), 0, 255)
        self.marking[i] = int(rng.integers(len(MARKINGS_BGR))) if rng.random() < cfg.marking_prob else -1
        self.marking_pos[i] = rng.uniform(-0.35, 0.35)

    def _place(self, i: int, pedestrian: bool, anywhere: bool, tries: int = 30) -> None:
        """Put agent ``i`` on a random lane (``anywhere``: at a random point along it, else where
        the lane enters the world), at a spot clear of the agents in that lane and, for a vehicle
        placed anywhere, outside the intersections. Where ``tries`` random spots are all taken (a
        world too small for its agents), the agent waits outside the world and tries again next
        frame as a new one."""
        roads, rng = self.roads, self.rng
        w, h = self.world_wh
        for _ in range(tries):
            centre, lanes, horizontal = pick_road(roads, rng)
            forward = bool(rng.integers(2))
            off = float(rng.choice(roads.lane_offsets(lanes, pedestrian)))
            # driving on the right: +x (E) uses +y side; +y (S) uses -x side
            if horizontal:
                d, lane, length = (0 if forward else 1), centre + (off if forward else -off), w
            else:
                d, lane, length = (2 if forward else 3), centre + (-off if forward else off), h
            along = rng.uniform(0, length) if anywhere else (0.0 if forward else float(length))
            xy = (along, lane) if horizontal else (lane, along)
            room = self._spot_room(i, np.array(xy), d, check_zones=anywhere)
            if room >= 0:
                self._enter_at_safe_speed(i, room)
                break
        else:
            xy = (-1e6, -1e6)                  # waiting: out of every view and every lane
        self.pos[i] = xy
        self.lane_off[i] = lane
        self.dir_idx[i] = d
        self.heading[i] = np.arctan2(DIRS[d, 1], DIRS[d, 0])
        self.placed[i] = True

    def _enter_at_safe_speed(self, i: int, room_px: float) -> None:
        """Slow agent ``i``, new in a lane, to a speed from which it can still stop within
        ``room_px`` behind the agent ahead."""
        brake = 2.0 * self._accel_px()[i]
        self.cur_speed[i] = min(self.cur_speed[i], float(safe_speed(np.array(room_px), np.array(brake))))

    def _spot_room(self, i: int, xy: NDArray[np.float64], d: int, check_zones: bool) -> float:
        """For agent ``i`` at ``xy`` (world px) heading ``d``: the room, px, from its front to the
        gap it keeps behind the nearest placed moving agent of its lane and kind ahead of it (inf:
        none), or -1 where the spot is not clear: closer than that gap to one of them (ahead or
        behind), or (``check_zones``) inside a crossing (a vehicle's spans the crossing road and
        its sidewalks, a pedestrian's the carriageway, as in ``right_of_way.next_crossing``)."""
        axis = 0 if d < 2 else 1
        half = self.size_px[i, 0] / 2
        ped = self.classes == PEDESTRIAN
        kind = int(ped[i])
        others = self.placed & ~self.static & (self.dir_idx == d) & (ped == ped[i])
        others[i] = False
        near = others & (np.abs(self.pos[:, 1 - axis] - xy[1 - axis]) < self.roads.lane_px * 0.4)
        need = half + self.size_px[:, 0] / 2 + _GAP_M[kind] * self.cfg.px_per_m
        ahead = (self.pos[:, axis] - xy[axis]) * (1.0 if d % 2 == 0 else -1.0)
        if np.any(near & (np.abs(ahead) < need)):
            return -1.0
        if check_zones:
            crossing = self.roads.v_roads if axis == 0 else self.roads.h_roads
            for centre, lanes in crossing:
                reach = self.roads.half_width(lanes) + (0.0 if kind else self.roads.sidewalk_px) + half
                if abs(xy[axis] - centre) < reach:
                    return -1.0
        front = near & (ahead > 0)
        return float((ahead - need)[front].min()) if front.any() else np.inf

    def _add_parked(self, parking_xyxy: NDArray[np.float64]) -> None:
        """Rows of parked cars filling each parking lot (static, annotated as targets). A lot may
        reach across a road or another lot: no car is parked on a road, or on a taken slot."""
        ppm, roads = self.cfg.px_per_m, self.roads
        taken: set[tuple[float, float]] = set()
        for x1, y1, x2, y2 in parking_xyxy:
            xs = np.arange(x1 + 1.5 * ppm, x2 - 1.5 * ppm, 3.0 * ppm)
            ys = np.arange(y1 + 3 * ppm, y2 - 3 * ppm, 6.0 * ppm)
            for y in ys:
                for x in xs:
                    if self.rng.random() < 0.25:
                        continue
                    on_road = any(abs(x - c) < roads.half_width(k) + roads.sidewalk_px + 1.5 * ppm
                                  for c, k in roads.v_roads) or any(
                        abs(y - c) < roads.half_width(k) + roads.sidewalk_px + 3 * ppm for c, k in roads.h_roads)
                    slot = (round(x / (3 * ppm)), round(y / (6 * ppm)))
                    if on_road or any(abs(slot[0] - a) < 1 and abs(slot[1] - b) < 1 for a, b in taken):
                        continue
                    taken.add(slot)
                    self._append_static(x, y)

    def _append_static(self, x: float, y: float) -> None:
        i = len(self.ids)
        arrays = ("ids", "classes", "pos", "dir_idx", "lane_off", "speed", "cur_speed",
                  "stop_left", "held", "heading", "size_px", "colour", "marking", "marking_pos", "static",
                  "placed")
        for name in arrays:
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.zeros((1,) + a.shape[1:], a.dtype)]))
        self._set_identity(i, pedestrian=False)
        self.classes[i] = 4
        self.size_px[i] = np.array([4.5, 1.9]) * self.cfg.px_per_m * self.rng.uniform(0.95, 1.05)
        self.pos[i] = (x, y)
        self.heading[i] = np.pi / 2 + (np.pi if self.rng.random() < 0.5 else 0.0)
        self.speed[i] = self.cur_speed[i] = 0.0
        self.static[i] = self.placed[i] = True

    # ------------------------------------------------------------------ motion
    def step(self) -> None:
        """Advance every moving agent by one frame."""
        cfg, rng = self.cfg, self.rng
        n = len(self.ids)
        moving = ~self.static
        ped = self.classes == PEDESTRIAN
        vehicles = moving & ~ped
        accel = self._accel_px()
        brake = 2.0 * accel
        # an agent that crossing traffic has held for 2 s (a gridlock of turning traffic, a
        # stream that leaves no gap) stops waiting for it until none holds it
        impatient = self.held > 2 * self.fps
        follow, lead, room_to_lead, lead_speed, held = self._follow(impatient)
        has_lead = lead >= 0
        line_gap, exit_along, give_way, in_zone = next_crossing(self)
        # start / continue stops (never inside an intersection)
        starts = vehicles & ~in_zone & (self.stop_left == 0) & (rng.random(n) < cfg.stop_prob_per_s / self.fps)
        lo, hi = (int(v * self.fps) for v in cfg.stop_duration_s)
        self.stop_left[starts] = rng.integers(lo, hi + 1, int(starts.sum()))
        # stop before a crossing that a vehicle moving across is in or reaches first (first
        # there, first through), or whose far side the queue ahead (under 1 m/s) leaves no room on
        beyond = np.full(n, np.inf)                                   # room past the crossing
        m = has_lead & np.isfinite(exit_along)
        beyond[m] = room_to_lead[m] + self.size_px[m, 0] / 2 - exit_along[m]
        blocked = vehicles & (lead_speed < cfg.px_per_m / self.fps) \
            & (beyond < self.size_px[:, 0] + _GAP_M[0] * cfg.px_per_m)
        stopping = self.cur_speed ** 2 / (2 * brake) + self.cur_speed / 2
        slack = STOP_LINE_M * cfg.px_per_m + self.cur_speed     # it may stop past the line, not in the crossing
        must_stop = ((moving & give_way & ~impatient) | blocked) \
            & (stopping <= np.maximum(line_gap, 0.0) + slack)          # else it is committed
        at_line = np.where(must_stop, safe_speed(line_gap, brake), np.inf)
        target = np.where(self.stop_left > 0, 0.0, self.speed)
        target = np.minimum(target, np.minimum(follow, at_line))
        self.cur_speed += np.clip(target - self.cur_speed, -brake, accel)
        # never into the agent ahead, whatever the braking
        room = np.where(has_lead, room_to_lead - 0.3 * cfg.px_per_m, np.inf)
        self.cur_speed = np.clip(self.cur_speed, 0.0, np.maximum(room, 0.0))
        self.stop_left = np.maximum(self.stop_left - 1, 0)
        self.held = np.where(held | (give_way & (self.cur_speed == 0)), self.held + 1, 0)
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
            if self.pos[i, 0] < -1e5:      # waiting for a clear spot: a few more tries per frame
                self._place(i, pedestrian=bool(ped[i]), anywhere=False, tries=3)
            else:
                self._spawn(i, pedestrian=bool(ped[i]), anywhere=False)

    def _accel_px(self) -> NDArray[np.float64]:
        """(N,) each agent's acceleration, px/frame per frame (braking is twice it)."""
        kind = (self.classes == PEDESTRIAN).astype(np.int64)
        return np.array(_ACCEL_M_S_PER_FRAME)[kind] * self.cfg.px_per_m / self.fps

    def _follow(self, impatient: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.int64],
                                                           NDArray[np.float64], NDArray[np.float64],
                                                           NDArray[np.bool_]]:
        """(N,) the speed, px/frame, from which each agent could brake to a stop with its gap
        behind the body ahead were that body to brake too (inf: none ahead), then what
        ``right_of_way.leaders`` returns."""
        kind = (self.classes == PEDESTRIAN).astype(np.int64)
        brake = 2.0 * self._accel_px()
        lead, room_to_lead, lead_speed, held = leaders(self, impatient)
        keep = room_to_lead - np.array(_GAP_M)[kind] * self.cfg.px_per_m
        follow = np.where(lead >= 0, safe_speed(keep + lead_speed ** 2 / (2 * brake), brake), np.inf)
        return follow, lead, room_to_lead, lead_speed, held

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
                    xy = self.pos[i].copy()
                    xy[axis] = line
                    room = self._spot_room(i, xy, new_d, check_zones=False)
                    if room < 0:
                        continue                   # the new lane is taken there: go straight on
                    self.pos[i, axis] = line
                    self.dir_idx[i] = new_d
                    self._enter_at_safe_speed(i, room)
                    return
