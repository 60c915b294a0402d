"""The synthetic world: a road grid on a textured ground, occluders, and moving agents.

Everything here is in *world pixels* (the ground texture at zoom 1, ``px_per_m`` per metre).
Agents follow lanes (vehicles) or sidewalks (pedestrians) of an axis-aligned road grid, turn at
intersections, stop and go, keep their distance to the body ahead in their path and give way
at intersections (``traffic.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.presets import SceneConfig

# VisDrone category id -> (length m, width m, share among vehicles); pedestrians are 1.
VEHICLE_TYPES = {4: (4.5, 1.9, 0.62), 5: (5.3, 2.1, 0.16), 6: (8.5, 2.5, 0.11), 9: (11.5, 2.6, 0.11)}
PEDESTRIAN = 1
PEDESTRIAN_SIZE_M = (0.75, 1.7)  # upright figure as seen by an oblique camera: width, height
LANE_M, SIDEWALK_M = 3.5, 2.5
DIRS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)  # E W S N (y down)
PALETTE_BGR = np.array([  # BGR body colours, most common first (white, silver, black, ...)
    [235, 235, 235], [180, 182, 185], [35, 35, 38], [40, 40, 190], [150, 80, 30],
    [60, 150, 230], [70, 120, 60], [200, 200, 60], [130, 60, 140], [90, 90, 90],
], dtype=np.float64)
MARKINGS_BGR = np.array([[0, 0, 255], [0, 255, 255], [255, 0, 0], [0, 200, 0], [255, 0, 255],
                      [255, 255, 0], [0, 128, 255], [20, 20, 20], [250, 250, 250]], np.float64)


@dataclass
class RoadGrid:
    """Axis-aligned roads. ``h_roads``/``v_roads``: (y or x centre px, lanes per direction)."""

    h_roads: list[tuple[float, int]]
    v_roads: list[tuple[float, int]]
    lane_px: float
    sidewalk_px: float

    def half_width(self, lanes: int) -> float:
        return lanes * self.lane_px

    def lane_offsets(self, lanes: int, pedestrian: bool) -> NDArray[np.float64]:
        """Signed offsets from the road centre of the lanes driving in the +axis direction."""
        if pedestrian:
            return np.array([lanes * self.lane_px + self.sidewalk_px / 2])
        return (np.arange(lanes) + 0.5) * self.lane_px


def build_roads(world_wh: tuple[int, int], cfg: SceneConfig, rng: np.random.Generator) -> RoadGrid:
    lane_px, sw_px = LANE_M * cfg.px_per_m, SIDEWALK_M * cfg.px_per_m

    def axis_roads(length: int) -> list[tuple[float, int]]:
        roads, pos = [], rng.uniform(0.15, 0.3) * 1000
        while pos < length - 150:
            roads.append((float(pos), int(rng.choice([1, 2, 2]))))
            pos += rng.uniform(420, 720)
        return roads

    w, h = world_wh
    h_roads, v_roads = axis_roads(h), axis_roads(w)
    if not h_roads and not v_roads:  # a world too small for the spacing (small --size): one road across it
        h_roads = [(h / 2, 1)]
    return RoadGrid(h_roads, v_roads, lane_px, sw_px)


def paint_ground(world_wh: tuple[int, int], roads: RoadGrid, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Render the (H, W, 3) BGR ground: grass, buildings, roads with lane markings, sidewalks."""
    w, h = world_wh
    low = rng.uniform(0, 1, (h // 32 + 2, w // 32 + 2, 1)).astype(np.float32)
    low = cv2.resize(low, (w, h), interpolation=cv2.INTER_CUBIC)[..., None]
    fine = rng.uniform(-1, 1, (h // 4 + 1, w // 4 + 1, 1)).astype(np.float32)
    fine = cv2.resize(fine, (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
    grass = np.array([60, 120, 80], np.float32) + low * np.array([20, 40, 30], np.float32) + fine * 12
    ground = np.clip(grass, 0, 255).astype(np.uint8)
    # buildings: textured roofs scattered over the blocks
    for _ in range(int(w * h / 90_000)):
        bw, bh = rng.uniform(60, 260, 2)
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        c = rng.uniform(70, 200) + rng.uniform(-25, 25, 3)
        cv2.rectangle(ground, (int(x), int(y)), (int(x + bw), int(y + bh)), c.tolist(), -1)
        cv2.rectangle(ground, (int(x + 8), int(y + 8)), (int(x + bw - 8), int(y + bh - 8)),
                      (c * 0.8).tolist(), 3)
    asphalt, walk = (72, 72, 75), (165, 168, 170)

    def road_rect(centre: float, half: float, horizontal: bool, colour: tuple[int, int, int]) -> None:
        if horizontal:
            cv2.rectangle(ground, (0, int(centre - half)), (w, int(centre + half)), colour, -1)
        else:
            cv2.rectangle(ground, (int(centre - half), 0), (int(centre + half), h), colour, -1)

    all_roads = [(c, n, True) for c, n in roads.h_roads] + [(c, n, False) for c, n in roads.v_roads]
    for c, n, hor in all_roads:
        road_rect(c, roads.half_width(n) + roads.sidewalk_px, hor, walk)
    for c, n, hor in all_roads:
        road_rect(c, roads.half_width(n), hor, asphalt)
    for c, n, hor in all_roads:  # lane markings: solid centre line, dashed lane separators
        length = w if hor else h
        for k in range(-n + 1, n):
            off = c + k * roads.lane_px
            for s in range(0, length, 60 if k else length):
                e = min(s + (30 if k else length), length)
                p1, p2 = ((s, int(off)), (e, int(off))) if hor else ((int(off), s), (int(off), e))
                cv2.line(ground, p1, p2, (200, 220, 230) if k else (60, 200, 230), 2)
    return ground


@dataclass
class Occluders:
    """Trees (circles) and bridges (axis-aligned rectangles over a road), world px."""

    trees_xyr: NDArray[np.float64]     # (T, 3)
    bridges_xyxy: NDArray[np.float64]  # (B, 4)

    def covered(self, points_xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(..., 2) points -> (...,) True where an occluder hides the point."""
        hidden = np.zeros(points_xy.shape[:-1], bool)
        for x, y, r in self.trees_xyr:
            hidden |= ((points_xy[..., 0] - x) ** 2 + (points_xy[..., 1] - y) ** 2) < r * r
        for x1, y1, x2, y2 in self.bridges_xyxy:
            hidden |= ((points_xy[..., 0] >= x1) & (points_xy[..., 0] <= x2)
                       & (points_xy[..., 1] >= y1) & (points_xy[..., 1] <= y2))
        return hidden


def pick_road(roads: RoadGrid, rng: np.random.Generator) -> tuple[float, int, bool]:
    """A random road: (centre px, lanes per direction, horizontal?)."""
    k = int(rng.integers(len(roads.h_roads) + len(roads.v_roads)))
    if k < len(roads.h_roads):
        return (*roads.h_roads[k], True)
    return (*roads.v_roads[k - len(roads.h_roads)], False)


def place_occluders(world_wh: tuple[int, int], roads: RoadGrid, cfg: SceneConfig,
                    rng: np.random.Generator) -> Occluders:
    w, h = world_wh
    trees = []
    for _ in range(cfg.num_trees):  # trees stand beside roads so that they hide traffic
        c, n, horizontal = pick_road(roads, rng)
        off = c + rng.choice([-1, 1]) * (roads.half_width(n) + rng.uniform(0, roads.sidewalk_px))
        along = rng.uniform(0, w if horizontal else h)
        x, y = (along, off) if horizontal else (off, along)
        trees.append((x, y, rng.uniform(2.5, 5.0) * cfg.px_per_m))
    bridges = []
    for _ in range(cfg.num_bridges):  # a bridge spans a road, hiding everything under it
        c, n, horizontal = pick_road(roads, rng)
        half_span = roads.half_width(n) + roads.sidewalk_px + 20
        along, width = rng.uniform(0.2, 0.8) * (w if horizontal else h), rng.uniform(6, 12) * cfg.px_per_m
        if horizontal:
            bridges.append((along, c - half_span, along + width, c + half_span))
        else:
            bridges.append((c - half_span, along, c + half_span, along + width))
    return Occluders(np.array(trees, np.float64).reshape(-1, 3), np.array(bridges, np.float64).reshape(-1, 4))
