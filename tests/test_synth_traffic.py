"""The synthetic traffic: agents brake for the body ahead in their path and give way at
intersections, so vehicles do not drive through each other (renderer version 4), nor through
pedestrians, and pedestrians do not walk through vehicles (version 7)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from amot_cli.synth import SyntheticScene, get_preset
from amot_cli.synth.traffic import Traffic, safe_speed
from amot_cli.synth.world import PEDESTRIAN, RoadGrid

FPS = 30.0
PPM = 14.0                      # the presets' px per metre
LANE = 3.5 * PPM                # 49 px; lane centres at +-24.5 px from a road's centre
SIDEWALK = 2.5 * PPM            # 35 px


def test_safe_speed_stops_within_the_room() -> None:
    # room 20 px, braking 0.5 px/frame per frame: v = (sqrt(0.25 + 8 * 0.5 * 20) - 0.5) / 2
    # = (8.95824 - 0.5) / 2 = 4.22912; the frames then cover about v^2 / (2 b) + v / 2
    # = 17.8854 + 2.1146 = 20 px
    v = float(safe_speed(np.array([20.0]), np.array([0.5]))[0])
    assert v == pytest.approx(4.22912, abs=1e-5)
    assert v * v / 1.0 + v / 2 == pytest.approx(20.0)
    assert safe_speed(np.array([-3.0]), np.array([0.5]))[0] == 0.0


def _traffic(roads: RoadGrid, n: int) -> Traffic:
    """``n`` cars on ``roads`` in a 3000 x 1000 px world, no random stops or turns; the caller
    places them."""
    cfg = get_preset("uav").with_overrides(num_vehicles=n, num_pedestrians=0, stop_prob_per_s=0.0,
                                           turn_prob=0.0)
    tr = Traffic((3000, 1000), roads, cfg, FPS, np.random.default_rng(0), np.zeros((0, 4)))
    tr.classes[:] = 4
    tr.size_px[:] = (4.5 * PPM, 1.9 * PPM)       # 63 x 26.6 px
    return tr


def _make_pedestrian(tr: Traffic, i: int) -> None:
    tr.classes[i] = PEDESTRIAN
    tr.size_px[i] = (0.75 * PPM, 1.7 * PPM)       # 10.5 x 23.8 px (world.PEDESTRIAN_SIZE_M)


def _put(tr: Traffic, i: int, xy: tuple[float, float], d: int, speed_m_s: float) -> None:
    """Agent ``i`` at ``xy`` heading ``d`` (0 E, 1 W, 2 S, 3 N) at ``speed_m_s``."""
    tr.pos[i] = xy
    tr.dir_idx[i] = d
    tr.heading[i] = (0.0, np.pi, np.pi / 2, -np.pi / 2)[d]
    tr.speed[i] = tr.cur_speed[i] = speed_m_s * PPM / FPS


def _overlap(tr: Traffic, i: int, j: int) -> float:
    """Area (px^2) shared by the footprints of agents i and j (a pedestrian's: its width squared,
    as the traffic's)."""
    sides = [(tr.size_px[k, 0],) * 2 if tr.classes[k] == PEDESTRIAN else tuple(tr.size_px[k]) for k in (i, j)]
    rects = [((*tr.pos[k],), side, float(np.degrees(tr.heading[k]))) for k, side in zip((i, j), sides)]
    kind, pts = cv2.rotatedRectangleIntersection(*rects)
    return 0.0 if kind == cv2.INTERSECT_NONE or pts is None else float(cv2.contourArea(pts))


def test_a_fast_car_brakes_in_time_behind_a_stopped_one() -> None:
    """18 m/s behind a car standing 28 m ahead (bumper to bumper): the follower stops at the
    1.5 m gap without ever braking harder than it can (7.2 m/s^2), i.e. without the last-resort
    clamp, and never touches it."""
    tr = _traffic(RoadGrid([(500.0, 1)], [], LANE, SIDEWALK), 2)
    _put(tr, 0, (800.0, 524.5), 0, 0.0)                  # standing: wants 0 m/s
    _put(tr, 1, (800.0 - 63 - 28 * PPM, 524.5), 0, 18.0)
    brake = 2 * 0.12 * PPM / FPS                          # px/frame per frame
    speeds = [tr.cur_speed[1]]
    for _ in range(150):
        tr.step()
        speeds.append(tr.cur_speed[1])
        assert _overlap(tr, 0, 1) == 0.0
    assert np.all(np.diff(speeds) >= -brake - 1e-9)
    assert speeds[-1] == 0.0
    bumper_gap_m = (tr.pos[0, 0] - tr.pos[1, 0] - 63) / PPM
    assert 0.3 <= bumper_gap_m <= 2.0


def test_a_car_gives_way_to_one_crossing_the_intersection() -> None:
    """A car crossing a one-lane intersection southbound at 4 m/s; an eastbound car at 10 m/s
    arrives before it has cleared, waits before the crossing, then goes on. The two never
    overlap."""
    tr = _traffic(RoadGrid([(500.0, 1)], [(1000.0, 1)], LANE, SIDEWALK), 2)
    _put(tr, 0, (975.5, 480.0), 2, 4.0)       # southbound lane: x = 1000 - 24.5, in the crossing
    _put(tr, 1, (700.0, 524.5), 0, 10.0)      # eastbound lane: y = 500 + 24.5
    entry = 1000 - LANE - SIDEWALK            # where the eastbound car's crossing begins
    waited = False
    for _ in range(200):
        tr.step()
        assert _overlap(tr, 0, 1) == 0.0
        front = tr.pos[1, 0] + 31.5
        a_inside = tr.pos[0, 1] - 31.5 < 500 + LANE + SIDEWALK
        if a_inside:
            assert front <= entry + 1e-6      # not in the crossing while the other is
            waited |= tr.cur_speed[1] == 0.0
    assert waited
    assert tr.pos[1, 0] > 1000 + LANE + SIDEWALK + 32     # and then across it


def test_the_later_of_two_cars_nearing_an_intersection_gives_way() -> None:
    """An eastbound car 10 m (1.0 s at 10 m/s) and a southbound one 15 m (1.5 s) from an empty
    crossing: the eastbound car, there first, keeps its speed; the southbound one slows and
    lets it through, never braking harder than it can (no last-resort stop) and never in the
    crossing at the same time."""
    tr = _traffic(RoadGrid([(500.0, 1)], [(1000.0, 1)], LANE, SIDEWALK), 2)
    reach = LANE + SIDEWALK                   # a crossing spans the road and its sidewalks
    _put(tr, 0, (1000 - reach - 10 * PPM - 31.5, 524.5), 0, 10.0)    # eastbound, front 10 m out
    _put(tr, 1, (975.5, 500 - reach - 15 * PPM - 31.5), 2, 10.0)     # southbound, front 15 m out
    brake = 2 * 0.12 * PPM / FPS
    v0, v1 = [tr.cur_speed[0]], [tr.cur_speed[1]]
    for _ in range(250):
        tr.step()
        v0.append(tr.cur_speed[0])
        v1.append(tr.cur_speed[1])
        assert _overlap(tr, 0, 1) == 0.0
        east_in = abs(tr.pos[0, 0] - 1000) < reach + 31.5
        south_in = abs(tr.pos[1, 1] - 500) < reach + 31.5
        assert not (east_in and south_in)
    assert np.all(np.diff(v0) >= -1e-9)                   # the first to arrive never slows
    assert min(v1) < 0.5 * v1[0]                          # the second gives way ...
    assert np.all(np.diff(v1) >= -brake - 1e-9)           # ... in time
    assert tr.pos[1, 1] > 500 + reach + 32                # and then crosses


@pytest.mark.parametrize("preset, seeds, limit", [("hard", (3000,), 0.05), ("uav", (11000, 11001, 11002), 0.01)])
def test_few_vehicles_overlap_in_busy_scenes(preset: str, seeds: tuple[int, ...], limit: float) -> None:
    """Share of the vehicle-frames (every moving or parked vehicle in the world) whose footprint
    overlaps another vehicle's: about 0.28 (hard) and 0.14 (uav) before renderer version 4;
    0.010 and 0.005 with version 6 (200 frames, seed 3000 / seeds 11000-11002), 0.020 and 0.006
    with version 7, whose vehicles also wait for pedestrians. What is left is mostly gridlock
    inside an intersection, which a vehicle held 2 s resolves by squeezing through, and a turn
    across the next lane. One seed's share swings with such a gridlock (`uav` 11000 alone:
    0.004 with version 6, 0.012 with version 7), so `uav` takes three."""
    hit, total = 0, 0
    for seed in seeds:
        scene = SyntheticScene(get_preset(preset), seed)
        tr = scene.traffic
        for _ in range(200):
            scene.next_frame(render=False)
            veh = np.flatnonzero((tr.classes != PEDESTRIAN) & (tr.pos[:, 0] > -1e5))   # not waiting outside
            radius = 0.5 * np.hypot(tr.size_px[veh, 0], tr.size_px[veh, 1])
            dist = np.linalg.norm(tr.pos[veh, None] - tr.pos[None, veh], axis=2)
            touching = set()
            for i, j in np.argwhere(np.triu(dist < radius[:, None] + radius[None], 1)):
                if _overlap(tr, veh[i], veh[j]) >= 1.0:
                    touching |= {i, j}
            hit, total = hit + len(touching), total + len(veh)
    assert hit / total < limit


def test_a_car_waits_for_a_pedestrian_crossing_its_lane() -> None:
    """A pedestrian walks south at 1.3 m/s across a one-lane-each-way road (carriageway y 451-549)
    on the crosswalk line x = 1066.5, about to enter the eastbound lane (its band y 506-543 for
    these two bodies); an eastbound car at 10 m/s, 9 m short of it, brakes,
    waits while the pedestrian is in its lane, and goes on once it has passed. The two never
    overlap (until version 7 the car drove through)."""
    tr = _traffic(RoadGrid([(500.0, 1)], [(1000.0, 1)], LANE, SIDEWALK), 2)
    _make_pedestrian(tr, 0)
    _put(tr, 0, (1066.5, 495.0), 2, 1.3)              # on the carriageway, entering the car's lane
    _put(tr, 1, (1066.5 - 5.25 - 9 * PPM - 31.5, 524.5), 0, 10.0)
    waited = False
    for _ in range(300):
        tr.step()
        assert _overlap(tr, 0, 1) == 0.0
        waited |= tr.cur_speed[1] == 0.0
    assert waited
    assert tr.pos[0, 1] > 549 and tr.pos[1, 0] > 1066.5 + 40     # both went on


def test_a_pedestrian_waits_at_the_kerb_for_a_car() -> None:
    """A pedestrian walking south reaches the kerb of the road (y 451) as an eastbound car at
    10 m/s comes within 1 s of the crossing: the pedestrian stops before the carriageway, the
    car passes without slowing, then the pedestrian crosses. They never overlap."""
    tr = _traffic(RoadGrid([(500.0, 1)], [(1000.0, 1)], LANE, SIDEWALK), 2)
    _make_pedestrian(tr, 0)
    _put(tr, 0, (1066.5, 451.0 - 1.5 * PPM - 12.0), 2, 1.3)   # its front 1.5 m from the kerb
    _put(tr, 1, (1000 - LANE - SIDEWALK - 8 * PPM - 31.5, 524.5), 0, 10.0)
    v_car, stood = [tr.cur_speed[1]], False
    for _ in range(300):
        tr.step()
        assert _overlap(tr, 0, 1) == 0.0
        v_car.append(tr.cur_speed[1])
        stood |= tr.cur_speed[0] == 0.0 and tr.pos[1, 0] < 1066.5
        if tr.pos[1, 0] < 1066.5 - 40:                              # the car not yet past
            assert tr.pos[0, 1] + 12.0 <= 451.0                     # the pedestrian off the road
    assert stood and min(v_car) == pytest.approx(v_car[0])
    assert tr.pos[0, 1] > 549


def test_pedestrians_seldom_stand_on_a_vehicle_in_busy_scenes() -> None:
    """Share of the pedestrian-frames whose ground point lies on a vehicle's footprint, `hard`
    seed 3000, 200 frames: 0.025 before version 7 (neither kind heeded the other, and a
    pedestrian could start inside a crossing), 0.0002 with it. What is left is the rear of a long
    vehicle swinging over the corner of a sidewalk as it turns."""
    scene = SyntheticScene(get_preset("hard"), 3000)
    tr = scene.traffic
    on, total = 0, 0
    for _ in range(200):
        scene.next_frame(render=False)
        ped = np.flatnonzero((tr.classes == PEDESTRIAN) & (tr.pos[:, 0] > -1e5))
        veh = np.flatnonzero((tr.classes != PEDESTRIAN) & (tr.pos[:, 0] > -1e5))
        d = tr.pos[ped][:, None, :] - tr.pos[veh][None]
        cos, sin = np.cos(tr.heading[veh]), np.sin(tr.heading[veh])
        along, across = d[..., 0] * cos + d[..., 1] * sin, -d[..., 0] * sin + d[..., 1] * cos
        on += int(((np.abs(along) < tr.size_px[veh, 0] / 2) & (np.abs(across) < tr.size_px[veh, 1] / 2)).any(1).sum())
        total += len(ped)
    assert on / total < 0.003
