"""Drawing of one synthetic frame: ground warp, shadows, bodies with markings, occluders, and
the camera's photometric effects (illumination drift, motion blur, noise)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.world import MARKINGS_BGR

VAN, TRUCK, BUS = 5, 6, 9   # VisDrone category ids
#: bumped whenever the drawing or its ground truth changes, so that caches of rendered scenes
#: know they are stale (2: each vehicle type its own top-down shape; 3: the visibility counts the
#: objects drawn over an object, not only trees and bridges; 4: vehicles no longer drive through
#: each other: they brake for the body ahead in their path and give way at intersections; 5: the
#: first frame's view lies in the camera's range, so frame 2 no longer jumps; the blur and noise
#: draw from their own generator, so a scene made without drawing has the same ground truth;
#: 6: a pedestrian is hidden where its drawn upright body lies under a tree or bridge, not where
#: its ground point does: a figure standing just below a canopy in the image was counted
#: visible while the canopy painted over it; 7: vehicles and pedestrians heed each other: a
#: vehicle waits for a pedestrian in its path or on the carriageway of its next crossing, a
#: pedestrian for a vehicle in its path or nearing the carriageway it is about to cross, and no
#: pedestrian starts inside a crossing -- up to 2 % of pedestrian-frames stood on a vehicle's roof;
#: the camera draws from its own generator, so a traffic change no longer moves it, and a jump
#: towards the world's edge goes the other way instead of being undone by the clamp)
RENDER_VERSION = 7
#: body sample points, in half-axis units of each object's drawn quad: a 5 x 5 grid over 80 %
#: of its length and width, row-major (rows along the width axis), as the occluder test's
BODY_GRID = np.linspace(-0.8, 0.8, 5)

if TYPE_CHECKING:
    from amot_cli.synth.scene import SyntheticScene

_SHADOW = (38, 40, 42)


def _shrink(poly: NDArray[np.float64], fx: float, fy: float, shift: float = 0.0,
            side: float = 0.0) -> NDArray[np.int32]:
    """Scale a 4-corner body polygon about its centre along its own axes (fx along length),
    the centre moved by ``shift`` half-lengths towards the front and ``side`` half-widths."""
    c = poly.mean(0)
    u = (poly[1] - poly[0]) / 2  # half length axis
    v = (poly[3] - poly[0]) / 2  # half width axis
    cc = c + u * shift + v * side
    pts = np.array([cc - u * fx - v * fy, cc + u * fx - v * fy, cc + u * fx + v * fy, cc - u * fx + v * fy])
    return np.round(pts * 16).astype(np.int32)


def _fill(img: NDArray[np.uint8], pts16: NDArray[np.int32], colour) -> None:
    cv2.fillConvexPoly(img, pts16, tuple(float(c) for c in colour), cv2.LINE_AA, 4)


_GLASS = (30, 32, 36)
_CARGO = np.array([205.0, 208.0, 206.0])   # the light box of a truck, tinted by the cab colour


def _draw_vehicle(img, poly, cls, colour, marking, marking_pos, zoom) -> None:
    """A vehicle seen from above, drawn by type as it looks from a drone: a car has a hood,
    windscreen, roof, rear window and trunk; a van a short hood and one long roof; a truck a cab
    and a light cargo box; a bus a windscreen at the very front, side window rows and a roof
    unit. Sizes alone do not tell the types apart (the camera zooms), the shapes do."""
    colour = np.asarray(colour, np.float64)
    off = np.array([2.5, 2.5]) * zoom
    _fill(img, _shrink(poly + off, 1.0, 1.0), _SHADOW)
    roof = np.clip(colour * 0.85 + 10, 0, 255)
    if cls == VAN:
        _fill(img, _shrink(poly, 1.0, 1.0), colour)
        _fill(img, _shrink(poly, 0.1, 0.82, 0.66), _GLASS)                   # windscreen
        _fill(img, _shrink(poly, 0.72, 0.8, -0.2), roof)                     # one long roof
        _fill(img, _shrink(poly, 0.025, 0.8, -0.93), colour * 0.55)          # rear doors' edge
    elif cls == TRUCK:
        _fill(img, _shrink(poly, 0.24, 0.92, 0.76), colour)                  # cab
        _fill(img, _shrink(poly, 0.05, 0.8, 0.9), _GLASS)                    # its windscreen
        _fill(img, _shrink(poly, 0.71, 1.0, -0.29), np.clip(_CARGO * 0.8 + colour * 0.2, 0, 255))  # box
    elif cls == BUS:
        _fill(img, _shrink(poly, 1.0, 1.0), colour)
        _fill(img, _shrink(poly, 0.04, 0.85, 0.95), _GLASS)                  # windscreen
        for side in (-0.8, 0.8):                                             # side window rows
            _fill(img, _shrink(poly, 0.82, 0.13, -0.05, side), colour * 0.45)
        _fill(img, _shrink(poly, 0.16, 0.45, 0.05), (150, 152, 150))         # roof unit
    else:
        _fill(img, _shrink(poly, 1.0, 1.0), colour)
        _fill(img, _shrink(poly, 0.12, 0.8, 0.45), _GLASS)                   # windscreen
        _fill(img, _shrink(poly, 0.42, 0.72, -0.05), roof)                   # roof
        _fill(img, _shrink(poly, 0.08, 0.7, -0.55), colour * 0.55)           # rear window
    if marking >= 0:
        _fill(img, _shrink(poly, 0.1, 0.35, marking_pos), MARKINGS_BGR[marking])


def pedestrian_shapes(poly: NDArray[np.float64]) -> dict[str, tuple]:
    """The drawn parts of an upright pedestrian whose (4, 2) image-px quad is ``poly``, in
    OpenCV's 4-bit fixed point (1/16 px): "legs", "torso" and "marking" rectangles as two
    corners each, "head" a circle as (centre, radius), and "shadow" an ellipse as (centre, half
    axes). The one geometry the painter (``_draw_pedestrian``) and pixel-level checks share."""
    x1, y1 = poly[:, 0].min(), poly[:, 1].min()
    x2, y2 = poly[:, 0].max(), poly[:, 1].max()
    w, h = x2 - x1, y2 - y1
    s = 16
    rect = lambda a, b, c, d: ((int(a * s), int(b * s)), (int(c * s), int(d * s)))  # noqa: E731
    return {"shadow": ((int((x1 + w * 0.8) * s), int(y2 * s)), (int(w * 0.7 * s), int(h * 0.12 * s))),
            "legs": rect(x1 + w * 0.2, y1 + h * 0.55, x2 - w * 0.2, y2),
            "torso": rect(x1, y1 + h * 0.2, x2, y1 + h * 0.6),
            "head": ((int((x1 + w / 2) * s), int((y1 + h * 0.11) * s)), int(max(w * 0.32, 1) * s)),
            "marking": rect(x1 + w * 0.25, y1 + h * 0.3, x2 - w * 0.25, y1 + h * 0.42)}


def _draw_pedestrian(img, poly, colour, marking) -> None:
    p = pedestrian_shapes(poly)
    col = lambda c: tuple(float(v) for v in c)  # noqa: E731
    cv2.ellipse(img, *p["shadow"], 0, 0, 360, _SHADOW, -1, cv2.LINE_AA, 4)
    cv2.rectangle(img, *p["legs"], col((45, 45, 60)), -1, cv2.LINE_AA, 4)
    cv2.rectangle(img, *p["torso"], col(colour), -1, cv2.LINE_AA, 4)
    cv2.circle(img, *p["head"], (120, 150, 190), -1, cv2.LINE_AA, 4)
    if marking >= 0:
        cv2.rectangle(img, *p["marking"], col(MARKINGS_BGR[marking]), -1, cv2.LINE_AA, 4)


def draw_order(polys: NDArray[np.float64], upright: NDArray[np.bool_], size: tuple[int, int]) -> list[int]:
    """The objects drawn, first to last: the vehicles in view, then the pedestrians in view (each
    in index order); a later one is painted over an earlier one. polys (N, 4, 2) image px corners;
    upright (N,) True for pedestrians; size (W, H)."""
    w, h = size
    in_view = ((polys[..., 0].max(1) > -5) & (polys[..., 0].min(1) < w + 5)
               & (polys[..., 1].max(1) > -5) & (polys[..., 1].min(1) < h + 5))
    return np.flatnonzero(in_view & ~upright).tolist() + np.flatnonzero(in_view & upright).tolist()


def body_points(polys: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4, 2) quads, corners in order around each -> (N, 25, 2) body sample points in the same
    coordinates: ``BODY_GRID`` in half-axis units along each quad's first edge (columns) and its
    last edge (rows), row-major. The drawn quad of every object, upright pedestrians included."""
    c = polys.mean(1)
    u, v = (polys[:, 1] - polys[:, 0]) / 2, (polys[:, 3] - polys[:, 0]) / 2   # half axes
    gu, gv = np.meshgrid(BODY_GRID, BODY_GRID)                    # gu along the first axis, per column
    return c[:, None] + gu.ravel()[None, :, None] * u[:, None] + gv.ravel()[None, :, None] * v[:, None]


def drawn_over(polys: NDArray[np.float64], order: list[int]) -> NDArray[np.bool_]:
    """(N, 25) True where an object's body sample point (``BODY_GRID`` over its quad, row-major)
    lies inside the quad of an object drawn after it; objects not drawn are all False.

    polys (N, 4, 2) image px corners, in order around each quad; order: ``draw_order``'s. The
    quads are convex (rotated rectangles), so a point is inside when it is on the same side of
    all four edges. Only pairs whose bounding boxes overlap are tested, so the cost follows the
    overlaps, not the square of the objects in view. Shadows are left out."""
    out = np.zeros((len(polys), BODY_GRID.size ** 2), bool)
    if len(order) < 2:
        return out
    q = polys[order]                                               # (D, 4, 2), drawing order
    lo, hi = q.min(1), q.max(1)
    overlap = ((lo[:, None, 0] < hi[None, :, 0]) & (lo[None, :, 0] < hi[:, None, 0])
               & (lo[:, None, 1] < hi[None, :, 1]) & (lo[None, :, 1] < hi[:, None, 1]))
    under, over = np.nonzero(np.triu(overlap, k=1))               # pairs: `over` drawn after `under`
    if not len(under):
        return out
    pts = body_points(q[under])                                   # (K, 25, 2)
    quad = q[over]                                                # (K, 4, 2)
    edges = np.roll(quad, -1, axis=1) - quad
    rel = pts[:, :, None, :] - quad[:, None, :, :]                # (K, 25, 4, 2)
    cross = edges[:, None, :, 0] * rel[..., 1] - edges[:, None, :, 1] * rel[..., 0]
    inside = (cross >= 0).all(-1) | (cross <= 0).all(-1)          # (K, 25)
    hidden = np.zeros((len(order), out.shape[1]), np.int32)
    np.add.at(hidden, under, inside)
    out[order] = hidden > 0
    return out


def draw_frame(scene: "SyntheticScene", m: NDArray[np.float64], polys: NDArray[np.float64],
               upright: NDArray[np.bool_], keep: NDArray[np.bool_]) -> tuple[NDArray[np.uint8], int]:
    """Render the (H, W, 3) BGR frame for camera matrix ``m`` (2x3 world->image); also return
    the motion blur's length in image px (0: a sharp frame)."""
    tr = scene.traffic
    w, h = scene.size
    img = cv2.warpAffine(scene.ground, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    zoom = float(np.hypot(m[0, 0], m[1, 0]))
    for i in draw_order(polys, upright, (w, h)):
        if upright[i]:
            _draw_pedestrian(img, polys[i], tr.colour[i], tr.marking[i])
        else:
            _draw_vehicle(img, polys[i], int(tr.classes[i]), tr.colour[i], tr.marking[i], tr.marking_pos[i],
                          zoom)
    occ = scene.occluders
    for x1, y1, x2, y2 in occ.bridges_xyxy:
        corners = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]]) @ m[:, :2].T + m[:, 2]
        _fill(img, np.round(corners * 16).astype(np.int32), (120, 124, 128))
        inner = corners.mean(0) + (corners - corners.mean(0)) * np.array([[0.9], [0.9], [0.9], [0.9]])
        cv2.polylines(img, [np.round(inner * 16).astype(np.int32)], True, (160, 165, 170), 2, cv2.LINE_AA, 4)
    if len(occ.trees_xyr):
        centres = occ.trees_xyr[:, :2] @ m[:, :2].T + m[:, 2]
        for (cx, cy), r in zip(centres, occ.trees_xyr[:, 2] * zoom):
            if -r < cx < w + r and -r < cy < h + r:
                cv2.circle(img, (int(cx * 16), int(cy * 16)), int(r * 16), (40, 95, 45), -1, cv2.LINE_AA, 4)
                cv2.circle(img, (int((cx - r * 0.2) * 16), int((cy - r * 0.2) * 16)), int(r * 0.6 * 16),
                           (55, 125, 60), -1, cv2.LINE_AA, 4)
    return _camera_effects(scene, img, scene.effects_rng)


def _camera_effects(scene: "SyntheticScene", img: NDArray[np.uint8], rng: np.random.Generator
                    ) -> tuple[NDArray[np.uint8], int]:
    """Illumination, motion blur and noise; returns the image and the blur length in px (0: none)."""
    cfg = scene.cfg
    k = 0
    t = scene.frame_index / scene.fps
    gain = 1.0 + cfg.illumination_amp * np.sin(2 * np.pi * t / 13.0 + scene.phase[2])
    cast = 1.0 + 0.3 * cfg.illumination_amp * np.sin(2 * np.pi * t / 7.0 + np.array([0.0, 2.1, 4.2]))
    img = cv2.multiply(img, tuple(float(v) for v in (gain * cast)) + (1.0,), dtype=cv2.CV_8U)
    if cfg.blur_prob > 0 and rng.random() < cfg.blur_prob:
        k = int(rng.integers(cfg.blur_px[0], cfg.blur_px[1] + 1)) | 1
        kernel = np.zeros((k, k), np.float32)
        angle = rng.uniform(0, np.pi)
        c, s = np.cos(angle) * (k // 2), np.sin(angle) * (k // 2)
        cv2.line(kernel, (int(k // 2 - c), int(k // 2 - s)), (int(k // 2 + c), int(k // 2 + s)), 1.0, 1)
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    if cfg.noise_std > 0:
        noise = scene.noise[int(rng.integers(len(scene.noise)))]
        dy, dx = (int(v) for v in rng.integers(0, 16, 2))
        h, w = img.shape[:2]
        img = cv2.add(img, noise[dy:dy + h, dx:dx + w], dtype=cv2.CV_8U)
    return img, k
