"""One synthetic UAV sequence: a moving, rotating, zooming, jumping camera over the world.

:class:`SyntheticScene` renders frames (BGR uint8) with their ground truth. All randomness comes
from one ``numpy.random.Generator`` seeded by the caller, so a seed fixes the output exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.presets import SceneConfig
from amot_cli.synth.render import body_points, draw_order, drawn_over
from amot_cli.synth.traffic import Traffic
from amot_cli.synth.world import PEDESTRIAN, build_roads, paint_ground, place_occluders

#: seconds of traffic simulated before the first frame: agents start at random places and
#: speeds, and two that start on a collision course through an intersection would otherwise
#: meet in the first frames at the traffic's last-resort stop
TRAFFIC_WARMUP_S = 2.0


@dataclass
class SynthFrame:
    """One frame and its ground truth (N objects, K ignored regions), image pixels.

    frame: 1-based frame number. image_bgr: (H, W, 3) uint8 or None when not rendered.
    ids (N,), boxes_xywh (N, 4) top-left x, y, width, height, classes (N,) VisDrone ids,
    visibility (N,) in [0, 1], ignore_xywh (K, 4) ignored regions,
    camera_shift_px: how far the image content moved since the previous frame (at the centre).
    motion_blur_px: the length of this frame's motion blur in image px (0: sharp, or not rendered).
    camera_jumped: a sudden camera jump (``SceneConfig.jump_prob_per_s``) moved the view between
    the previous frame and this one.
    """

    frame: int
    image_bgr: NDArray[np.uint8] | None
    ids: NDArray[np.int64]
    boxes_xywh: NDArray[np.float32]
    classes: NDArray[np.int64]
    visibility: NDArray[np.float32]
    ignore_xywh: NDArray[np.float32]
    camera_shift_px: float
    motion_blur_px: int = 0
    camera_jumped: bool = False


def inside_share(polys: NDArray[np.float64], size: tuple[int, int]) -> NDArray[np.float64]:
    """(N,) the share of each object's bounding box (of ``polys`` (N, 4, 2) image px corners)
    inside the (W, H) image."""
    w, h = size
    x1, y1 = polys[..., 0].min(1), polys[..., 1].min(1)
    x2, y2 = polys[..., 0].max(1), polys[..., 1].max(1)
    cx1, cy1, cx2, cy2 = np.clip(x1, 0, w), np.clip(y1, 0, h), np.clip(x2, 0, w), np.clip(y2, 0, h)
    return np.clip(cx2 - cx1, 0, None) * np.clip(cy2 - cy1, 0, None) / np.maximum((x2 - x1) * (y2 - y1), 1e-6)


class SyntheticScene:
    """A sequence generator. ``size`` is (width, height) in pixels."""

    def __init__(self, cfg: SceneConfig, seed: int, size: tuple[int, int] = (1280, 720),
                 fps: float = 30.0) -> None:
        self.cfg, self.size, self.fps = cfg, size, fps
        self.rng = rng = np.random.default_rng(seed)
        #: the drawing's random effects (blur, noise) have their own stream, so that the world,
        #: traffic and camera -- the ground truth -- are the same with ``render=False``
        self.effects_rng = np.random.default_rng([seed, 1])
        #: and the camera (its path, jumps, JPEG quality and noise patterns) has its own, so that a
        #: change to how the traffic moves does not move the camera (up to renderer version 6 it
        #: drew from the traffic's stream)
        self.camera_rng = cam = np.random.default_rng([seed, 2])
        w, h = size
        self.world_wh = (int(w * cfg.world_scale), int(h * cfg.world_scale))
        self.roads = build_roads(self.world_wh, cfg, rng)
        self.ground = paint_ground(self.world_wh, self.roads, rng)
        self.occluders = place_occluders(self.world_wh, self.roads, cfg, rng)
        self.parking_xyxy = self._parking_lots()
        self.traffic = Traffic(self.world_wh, self.roads, cfg, fps, rng, self.parking_xyxy)
        ww, wh = self.world_wh
        self.centre = np.array([ww / 2, wh / 2]) + cam.uniform(-0.1, 0.1, 2) * self.world_wh
        angle = cam.uniform(0, 2 * np.pi)
        self.pan_dir = np.array([np.cos(angle), np.sin(angle)])
        # the first frame's view already lies in the camera's range (up to renderer version 4 it
        # could start outside, and the clamp of the first move moved it by up to 300 px on frame 2)
        self._clamp_centre()
        self.rot0 = cam.uniform(-np.pi, np.pi) if cfg.rotation_deg_per_s > 0 else 0.0
        self.phase = cam.uniform(0, 2 * np.pi, 3)
        self.jpeg_q = int(cam.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        self.noise = [cam.normal(0, cfg.noise_std, (h + 16, w + 16, 3)).astype(np.int16) for _ in range(2)]
        for _ in range(int(TRAFFIC_WARMUP_S * fps)):
            self.traffic.step()
        self.frame_index = 0
        self._prev_matrix: NDArray[np.float64] | None = None

    def _parking_lots(self) -> NDArray[np.float64]:
        """VisDrone-style ignored regions: parking lots beside roads, world px (x1 y1 x2 y2)."""
        lots = []
        ppm, ww = self.cfg.px_per_m, self.world_wh[0]
        for _ in range(self.cfg.num_ignore_regions if self.roads.h_roads else 0):  # lots sit beside h roads
            c, n = self.roads.h_roads[int(self.rng.integers(len(self.roads.h_roads)))]
            y1 = c + self.roads.half_width(n) + self.roads.sidewalk_px + 2 * ppm
            x1 = self.rng.uniform(0.2, 0.6) * ww
            lots.append((x1, y1, x1 + 30 * ppm, y1 + 13 * ppm))
            cv2.rectangle(self.ground, (int(x1), int(y1)), (int(x1 + 30 * ppm), int(y1 + 13 * ppm)),
                          (95, 95, 98), -1)
        return np.array(lots, np.float64).reshape(-1, 4)

    # ------------------------------------------------------------------ camera
    def _camera_matrix(self) -> NDArray[np.float64]:
        """2x3 world->image affine: image = zoom * R(theta) (world - centre) + frame centre."""
        cfg, t = self.cfg, self.frame_index / self.fps
        z_lo, z_hi = cfg.zoom_range
        zoom = (z_lo + z_hi) / 2 + (z_hi - z_lo) / 2 * np.sin(2 * np.pi * t / cfg.zoom_period_s + self.phase[0])
        theta = self.rot0 + np.deg2rad(cfg.rotation_deg_per_s) * cfg.zoom_period_s / (2 * np.pi) * np.sin(
            2 * np.pi * t / cfg.zoom_period_s + self.phase[1])
        c, s = np.cos(theta) * zoom, np.sin(theta) * zoom
        w, h = self.size
        a = np.array([[c, -s], [s, c]])
        return np.hstack([a, (np.array([w / 2, h / 2]) - a @ self.centre)[:, None]])

    def _move_camera(self) -> None:
        cfg, rng = self.cfg, self.camera_rng
        self.pan_dir = self.pan_dir + rng.normal(0, 0.03, 2)
        self.pan_dir /= np.linalg.norm(self.pan_dir)
        self.centre = self.centre + self.pan_dir * cfg.pan_speed_px / cfg.zoom_range[0]
        self._jumped = bool(rng.random() < cfg.jump_prob_per_s / self.fps)
        before = self.centre.copy()
        if self._jumped:
            angle = rng.uniform(0, 2 * np.pi)
            size = rng.uniform(*cfg.jump_px)
            step = size * np.array([np.cos(angle), np.sin(angle)])
            # until version 7 the clamp below could undo a jump: along an axis where the view has
            # no room (a world barely larger than the view) it jumps along the other only, and
            # towards an edge it jumps the other way
            lo, hi = self._centre_range()
            free = hi - lo > 1.0
            if free.any() and not free.all():
                step = np.where(free, np.where(step >= 0, size, -size), 0.0)
            target = self.centre + step
            step[(target < lo) | (target > hi)] *= -1
            self.centre = self.centre + step
        self._clamp_centre()
        # a jump is one only where the view moved (a clamp can still take part of it back)
        self._jumped = self._jumped and bool(np.hypot(*(self.centre - before)) >= cfg.jump_px[0] / 2)

    def _centre_range(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The lowest and highest view centre (world px, (2,) each) at which the whole frame stays
        on the world at the lowest zoom."""
        margin = 0.5 * np.hypot(*self.size) / self.cfg.zoom_range[0]
        return np.array([margin, margin]), np.maximum(np.array([margin, margin]), np.array(self.world_wh) - margin)

    def _clamp_centre(self) -> None:
        """Keep the view centre in ``_centre_range``; the pan reverses along an axis it hit."""
        lo, hi = self._centre_range()
        outside = (self.centre < lo) | (self.centre > hi)
        self.pan_dir[outside] *= -1
        self.centre = np.clip(self.centre, lo, hi)

    # ------------------------------------------------------------------ frames
    def next_frame(self, render: bool = True) -> SynthFrame:
        """Advance one frame and return it (``render=False`` skips drawing: ground truth only)."""
        self._jumped = False
        if self.frame_index > 0:
            self.traffic.step()
            self._move_camera()
        self.frame_index += 1
        m = self._camera_matrix()
        shift = 0.0 if self._prev_matrix is None else float(np.hypot(*(m[:, 2] - self._prev_matrix[:, 2]
                                                                        + (m[:, :2] - self._prev_matrix[:, :2]) @ self.centre)))
        self._prev_matrix = m
        polys, upright = self._object_polygons(m)
        ids, boxes, classes, vis, keep = self._annotate(polys, upright)
        image, blur_px = self._draw(m, polys, upright, keep) if render else (None, 0)
        ign = self._project_boxes(m, self.parking_xyxy)
        return SynthFrame(self.frame_index, image, ids, boxes, classes, vis, ign, shift, blur_px, self._jumped)

    def _object_polygons(self, m: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """(N, 4, 2) image-pixel corners of every agent; pedestrians are upright in the image."""
        tr = self.traffic
        zoom = float(np.hypot(m[0, 0], m[1, 0]))
        centres = tr.pos @ m[:, :2].T + m[:, 2]
        upright = tr.classes == PEDESTRIAN
        half = tr.size_px / 2
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
        cos, sin = np.cos(tr.heading), np.sin(tr.heading)
        corners_world = np.empty((len(tr.ids), 4, 2))
        lx, ly = local[None, :, 0] * half[:, 0:1], local[None, :, 1] * half[:, 1:2]
        corners_world[..., 0] = tr.pos[:, 0:1] + lx * cos[:, None] - ly * sin[:, None]
        corners_world[..., 1] = tr.pos[:, 1:2] + lx * sin[:, None] + ly * cos[:, None]
        polys = corners_world @ m[:, :2].T + m[:, 2]
        # pedestrians: an upright figure (w x h) standing on its ground point
        ped_w, ped_h = half[upright, 0] * zoom, tr.size_px[upright, 1] * zoom
        base = centres[upright]
        polys[upright] = np.stack([
            np.stack([base[:, 0] - ped_w, base[:, 1] - ped_h], 1),
            np.stack([base[:, 0] + ped_w, base[:, 1] - ped_h], 1),
            np.stack([base[:, 0] + ped_w, base[:, 1]], 1),
            np.stack([base[:, 0] - ped_w, base[:, 1]], 1)], 1)
        return polys, upright

    def frame_polygons(self) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The (N, 4, 2) image-px corners and (N,) upright flags of every agent in the frame that
        ``next_frame`` last returned (indices as ``self.traffic``'s)."""
        return self._object_polygons(self._prev_matrix)

    def hidden_body_points(self, polys: NDArray[np.float64], upright: NDArray[np.bool_]
                           ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Each agent's 5x5 body sample points (``render.body_points`` over its drawn quad):
        (N, 25) under a tree or bridge, and (N, 25) under an object drawn after it
        (``render.drawn_over``). polys, upright: as ``frame_polygons`` (the last frame's camera).

        Trees and bridges are painted over every body, so a point is hidden where it lies under
        one in the image. The points are mapped back through the camera's affine matrix and
        tested in world coordinates, where the occluders are defined; for a vehicle, drawn flat
        through that matrix, this is the world test of its footprint; an upright pedestrian's
        points cover its figure from feet to head."""
        m = self._prev_matrix
        pts_px = body_points(polys)                                          # (N, 25, 2)
        pts_world = (pts_px - m[:, 2]) @ np.linalg.inv(m[:, :2]).T
        return self.occluders.covered(pts_world), drawn_over(polys, draw_order(polys, upright, self.size))

    def _annotate(self, polys: NDArray[np.float64], upright: NDArray[np.bool_]):
        """Boxes clipped to the image, visibility = unoccluded share x inside-image share. A body
        sample point is occluded under a tree or bridge, or under an object drawn after this one
        (where the traffic lets vehicles overlap, or a pedestrian stands in front of another: what
        is painted over is not seen)."""
        w, h = self.size
        cx1, cy1 = np.clip(polys[..., 0].min(1), 0, w), np.clip(polys[..., 1].min(1), 0, h)
        cx2, cy2 = np.clip(polys[..., 0].max(1), 0, w), np.clip(polys[..., 1].max(1), 0, h)
        inside = inside_share(polys, self.size)
        static, over = self.hidden_body_points(polys, upright)
        vis = (1.0 - (static | over).mean(1)) * inside
        keep = (inside >= 0.4) & ((cx2 - cx1) >= 2) & ((cy2 - cy1) >= 2)
        tr = self.traffic
        boxes = np.stack([cx1, cy1, cx2 - cx1, cy2 - cy1], 1)[keep].astype(np.float32)
        return (tr.ids[keep].copy(), boxes, tr.classes[keep].copy(), vis[keep].astype(np.float32), keep)

    def _project_boxes(self, m: NDArray[np.float64], xyxy: NDArray[np.float64]) -> NDArray[np.float32]:
        if len(xyxy) == 0:
            return np.zeros((0, 4), np.float32)
        corners = np.stack([xyxy[:, [0, 1]], xyxy[:, [2, 1]], xyxy[:, [2, 3]], xyxy[:, [0, 3]]], 1)
        img = corners @ m[:, :2].T + m[:, 2]
        w, h = self.size
        x1, y1 = np.clip(img[..., 0].min(1), 0, w), np.clip(img[..., 1].min(1), 0, h)
        x2, y2 = np.clip(img[..., 0].max(1), 0, w), np.clip(img[..., 1].max(1), 0, h)
        ok = (x2 - x1 > 1) & (y2 - y1 > 1)
        return np.stack([x1, y1, x2 - x1, y2 - y1], 1)[ok].astype(np.float32)

    def _draw(self, m, polys, upright, keep) -> tuple[NDArray[np.uint8], int]:
        from amot_cli.synth.render import draw_frame

        return draw_frame(self, m, polys, upright, keep)
