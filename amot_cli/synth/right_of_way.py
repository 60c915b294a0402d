"""Right of way in the synthetic world: what lies ahead of each agent and whom it gives way to.

Two queries over all agents of a ``Traffic`` at once, read by ``Traffic.step``: ``leaders``,
the nearest body across each agent's path ahead (car following, and pedestrians and vehicles
heeding each other), and ``next_crossing``, each agent's next intersection and whether it must
give way there. Pure functions of the agents' state (they change nothing and draw no random
numbers). Units: world px and frames.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.world import DIRS, PEDESTRIAN

if TYPE_CHECKING:
    from amot_cli.synth.traffic import Traffic

#: the gap, m, an agent keeps before a stop line
STOP_LINE_M = 1.0
#: a vehicle gives way to crossing traffic that reaches the intersection before it within this, s
YIELD_HORIZON_S = 2.0


def travel_axes(t: Traffic) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """(N,) each agent's travel axis (0: x, 1: y) and (N,) its sign along it (+1 or -1)."""
    return np.where(t.dir_idx < 2, 0, 1), np.where(t.dir_idx % 2 == 0, 1.0, -1.0)


def along_axes(t: Traffic) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(N,) position along each agent's travel direction and (N,) across it, world px."""
    axis, sign = travel_axes(t)
    rows = np.arange(len(t.ids))
    return t.pos[rows, axis] * sign, t.pos[rows, 1 - axis]


def leaders(t: Traffic, impatient: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                            NDArray[np.float64], NDArray[np.bool_]]:
    """For each agent, the nearest moving agent, vehicle or pedestrian, whose body lies across
    its path ahead: (N,) its index (-1: none), (N,) the room from the agent's front to that
    body's near edge, px (inf: none), and (N,) that body's speed along the agent's direction,
    px/frame (0 unless it drives the same way). Crossing or turning bodies count, but only
    once clear of the agent: two that already overlap across each other must not hold each
    other still; ``impatient`` (N,) agents heed only those driving their way among their own
    kind (a vehicle always waits for a pedestrian, and a pedestrian for a vehicle). Also (N,)
    whether a crossing body of its own kind within 2 m holds the agent (impatient or not).
    Footprints: a vehicle's length x width, a pedestrian's width squared."""
    n = len(t.ids)
    ped = t.classes == PEDESTRIAN
    axis, sign = travel_axes(t)
    rows = np.arange(n)
    along, lateral = along_axes(t)
    other_along = t.pos[:, axis].T * sign[:, None]            # [i, j]: j in i's frame
    other_lateral = t.pos[:, 1 - axis].T
    length = t.size_px[:, 0]
    width = np.where(ped, t.size_px[:, 0], t.size_px[:, 1])
    travel = np.arctan2(DIRS[t.dir_idx, 1], DIRS[t.dir_idx, 0])
    rel = t.heading[None, :] - travel[:, None]
    c, s = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    ext_along = 0.5 * (c * length[None] + s * width[None])
    ext_across = 0.5 * (s * length[None] + c * width[None])
    room = other_along - ext_along - (along + length / 2)[:, None]
    same_dir = t.dir_idx[:, None] == t.dir_idx[None, :]
    in_path = ((np.abs(other_lateral - lateral[:, None]) < ext_across + width[:, None] / 2)
               & (other_along > along[:, None])
               & ~t.static[None, :] & ~t.static[:, None] & ~np.eye(n, dtype=bool))
    same_kind = ped[:, None] == ped[None, :]
    crossing = np.where(in_path & ~same_dir & same_kind & (room >= 0), room, np.inf).min(axis=1)
    heeded = ~impatient[:, None] | ~same_kind      # patience runs out for one's own kind only
    room = np.where(in_path & (same_dir | ((room >= 0) & heeded)), room, np.inf)
    lead = room.argmin(axis=1)
    dist = room[rows, lead]
    found = np.isfinite(dist)
    speed = np.where(found & same_dir[rows, lead], t.cur_speed[lead], 0.0)
    held = crossing < 2.0 * t.cfg.px_per_m
    return np.where(found, lead, -1), dist, speed, held


def next_crossing(t: Traffic) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                                       NDArray[np.bool_]]:
    """For each agent, the next crossing road ahead (until its front is in it): (N,) room from
    its front to that crossing's stop line, px (< 0: over the line; inf: none ahead); (N,) the
    crossing's far edge along the travel direction, relative to the agent's centre, px; (N,)
    whether the agent should give way there: a vehicle moving across the agent's road is in
    that intersection at over 1 m/s, or will reach it before the agent does and within
    ``YIELD_HORIZON_S`` (one standing there is a body in its path or not), or, for a
    vehicle, a pedestrian walking across its road is on the carriageway there; and (N,)
    whether the agent's body is inside any crossing now. A vehicle's crossing spans the
    crossing road and its sidewalks, a pedestrian's only the carriageway."""
    n, roads, cfg = len(t.ids), t.roads, t.cfg
    line_gap, exit_along = np.full(n, np.inf), np.full(n, np.inf)
    in_zone = np.zeros(n, bool)
    nxt_cell = np.full((n, 2), -1)                       # (h road, v road) of the next crossing
    # per intersection (h road, v road), the earliest frame at which a vehicle moving along
    # h / v roads is in it: 0 while in it at over 1 m/s, else its time to the crossing
    # when that is under YIELD_HORIZON_S
    arrival = {True: np.full((len(roads.h_roads), len(roads.v_roads)), np.inf), False: None}
    arrival[False] = arrival[True].copy()
    walkers = {True: np.zeros(arrival[True].shape, bool), False: np.zeros(arrival[True].shape, bool)}
    own_arrival = np.full(n, np.inf)                     # frames to the next crossing
    slowest = cfg.px_per_m / t.fps
    along, lateral = along_axes(t)
    ped = t.classes == PEDESTRIAN
    half = t.size_px[:, 0] / 2
    for horizontal in (True, False):
        own, crossing = (roads.h_roads, roads.v_roads) if horizontal else (roads.v_roads, roads.h_roads)
        sel = np.flatnonzero(~t.static & ((t.dir_idx < 2) == horizontal))
        if not len(sel) or not own or not crossing:
            continue
        road = np.abs(lateral[sel, None] - np.array([c for c, _ in own])[None]).argmin(1)
        centre = np.array([c for c, _ in crossing])[None] * np.where(t.dir_idx[sel] % 2 == 0, 1.0, -1.0)[:, None]
        reach = np.array([roads.half_width(k) for _, k in crossing])[None] \
            + np.where(ped[sel], 0.0, roads.sidewalk_px)[:, None]    # (S, C)
        front, rear = along[sel] + half[sel], along[sel] - half[sel]
        to_entry = centre - reach - front[:, None]
        inside = (to_entry < 0) & (rear[:, None] < centre + reach)
        in_zone[sel] = inside.any(1)
        moving_vehicle = ~ped[sel] & (t.cur_speed[sel] > slowest)
        s_in, c_in = np.nonzero(inside & moving_vehicle[:, None])
        cells = (road[s_in], c_in) if horizontal else (c_in, road[s_in])
        arrival[horizontal][cells] = 0.0
        s_in, c_in = np.nonzero(inside & ped[sel][:, None])       # pedestrians on a carriageway
        walkers[horizontal][(road[s_in], c_in) if horizontal else (c_in, road[s_in])] = True
        ahead = np.where(to_entry > 0, to_entry, np.inf)     # until the front is in it
        nxt = ahead.argmin(1)
        rows = np.arange(len(sel))
        eta = np.where(moving_vehicle, ahead[rows, nxt] / np.maximum(t.cur_speed[sel], 1e-9), np.inf)
        own_arrival[sel] = eta
        soon = np.flatnonzero(eta < YIELD_HORIZON_S * t.fps)
        cells = (road[soon], nxt[soon]) if horizontal else (nxt[soon], road[soon])
        np.minimum.at(arrival[horizontal], cells, eta[soon])
        line_gap[sel] = ahead[rows, nxt] - STOP_LINE_M * cfg.px_per_m   # < 0: over the line
        found = np.isfinite(line_gap[sel])
        exit_along[sel] = np.where(found, (centre + reach)[rows, nxt] - along[sel], np.inf)
        cell = np.stack([road, nxt], 1) if horizontal else np.stack([nxt, road], 1)
        nxt_cell[sel] = np.where(found[:, None], cell, -1)
    give_way = np.zeros(n, bool)
    for horizontal in (True, False):
        sel = np.flatnonzero((nxt_cell[:, 0] >= 0) & ((t.dir_idx < 2) == horizontal))
        cell = (nxt_cell[sel, 0], nxt_cell[sel, 1])
        give_way[sel] = (arrival[not horizontal][cell] < own_arrival[sel]) | (walkers[not horizontal][cell] & ~ped[sel])
    return line_gap, exit_along, give_way, in_zone
