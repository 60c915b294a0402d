"""Scene builders for the tracker tests: ground truth -> detections + synthetic ReID maps.

Independent of any network. Optional clutter: false detections (det id -1) with random
boxes and vectors. Ground truth is a list of ``Gt`` frames (the fields of
``amot_cli.synth.iter_sequence`` frames: frame, ids, boxes_xywh, classes). Each identity gets a
random unit vector (look-alike pairs: nearly equal vectors); each frame's embedding of an
object is that vector + small noise, re-normalised. The map (D, H*W), stride 4, ratio 1, no
pad, holds low-similarity noise unit vectors, each visible object's embedding at its centre
cell, weaker copies in the 3x3 neighbourhood, and reg = the true centre's sub-cell offset.
A detection's embedding is the map vector at its centre cell (as in the JDE decoder).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import Detections, ReidFrame
from amot_cli.tracking import Tracker, TrackedObjects
from amot_cli.tracking.costs import iou_matrix

STRIDE = 4


@dataclass
class Gt:
    frame: int
    ids: NDArray[np.int64]
    boxes_xywh: NDArray[np.float64]
    classes: NDArray[np.int32]


@dataclass
class SceneFrame:
    gt: Gt
    dets: Detections
    reid: ReidFrame
    det_gt_ids: NDArray[np.int64]


@dataclass
class SceneOptions:
    dim: int = 64
    size_wh: tuple[int, int] = (640, 384)
    score: float = 0.8
    box_noise_px: float = 0.3
    box_noise_rel: float = 0.0       # extra corner noise, std as a fraction of the box w / h
    emb_noise: float = 0.01
    lookalikes: list[tuple[int, int]] = field(default_factory=list)   # (id, twin id)
    lookalike_cos: float = 0.95
    missing: set[tuple[int, int]] = field(default_factory=set)  # (frame, id): no detection
    hidden: set[tuple[int, int]] = field(default_factory=set)   # (frame, id): not in the map
    scores: dict[tuple[int, int], float] = field(default_factory=dict)
    clutter_per_frame: float = 0.0   # mean number (Poisson) of false detections per frame
    clutter_score: tuple[float, float] = (0.3, 0.7)   # their score range (uniform)
    seed: int = 0


def linear_gt(starts_xy: list[tuple[float, float]], velocities_xy: list[tuple[float, float]],
              num_frames: int, box_wh: tuple[float, float] = (30.0, 30.0),
              classes: list[int] | None = None, jumps: dict[int, tuple[float, float]] | None = None,
              ids: list[int] | None = None) -> list[Gt]:
    """Constant-velocity objects; ``jumps[frame] = (dx, dy)`` shifts everything from that frame
    on (a camera jump)."""
    n = len(starts_xy)
    ids_a = np.array(ids if ids is not None else range(1, n + 1), np.int64)
    cls = np.array(classes if classes is not None else [4] * n, np.int32)
    start, vel = np.array(starts_xy, float), np.array(velocities_xy, float)
    offset = np.zeros(2)
    out = []
    for f in range(1, num_frames + 1):
        offset = offset + np.array((jumps or {}).get(f, (0.0, 0.0)))
        c = start + vel * (f - 1) + offset
        boxes = np.column_stack([c[:, 0] - box_wh[0] / 2, c[:, 1] - box_wh[1] / 2,
                                 np.full(n, box_wh[0]), np.full(n, box_wh[1])])
        out.append(Gt(f, ids_a.copy(), boxes, cls.copy()))
    return out


def synth_gt(seed: int = 1, num_frames: int = 60, size_wh: tuple[int, int] = (1280, 720),
             preset: str = "uav") -> list[Gt]:
    """Ground truth from ``amot synth`` (visible objects only)."""
    from amot_cli.synth import iter_sequence

    out = []
    for f in iter_sequence(preset=preset, seed=seed, num_frames=num_frames, size=size_wh,
                           render=False):
        keep = np.asarray(f.visibility) > 0.3
        out.append(Gt(int(f.frame), np.asarray(f.ids)[keep], np.asarray(f.boxes_xywh, float)[keep],
                      np.asarray(f.classes, np.int32)[keep]))
    return out


def build_scene(gt: list[Gt], opt: SceneOptions | None = None) -> list[SceneFrame]:
    return list(iter_scene(gt, opt))


def iter_scene(gt: list[Gt], opt: SceneOptions | None = None) -> Iterator[SceneFrame]:
    """``build_scene`` one frame at a time (a 1280x720 map is 57600 x dim floats a frame)."""
    opt = opt or SceneOptions()
    rng = np.random.default_rng(opt.seed)
    w, h = opt.size_wh
    mh, mw = h // STRIDE, w // STRIDE
    base = _unit(rng.standard_normal((opt.dim, mh * mw)).astype(np.float32), axis=0)
    all_ids = sorted({int(i) for g in gt for i in g.ids})
    vec = {i: _unit(rng.standard_normal(opt.dim)) for i in all_ids}
    for a, b in opt.lookalikes:   # twin: cos(vec[a], vec[b]) = lookalike_cos
        ortho = _unit(vec[b] - (vec[b] @ vec[a]) * vec[a])
        vec[b] = opt.lookalike_cos * vec[a] + np.sqrt(1 - opt.lookalike_cos ** 2) * ortho
    for g in gt:
        emap = np.roll(base, int(rng.integers(0, mh * mw)), axis=1)
        reg = np.full((2, mh * mw), 0.5, np.float32)
        boxes, scores, classes, embs, det_ids = [], [], [], [], []
        for oid, (x, y, bw, bh), cls in zip(g.ids, g.boxes_xywh, g.classes):
            oid = int(oid)
            cx, cy = x + bw / 2, y + bh / 2
            e = _unit(vec[oid] + opt.emb_noise * rng.standard_normal(opt.dim)).astype(np.float32)
            gx, gy = int(np.floor(cx / STRIDE)), int(np.floor(cy / STRIDE))
            inside = 0 <= gx < mw and 0 <= gy < mh
            if inside and (g.frame, oid) not in opt.hidden:
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        if (dx or dy) and 0 <= gx + dx < mw and 0 <= gy + dy < mh:
                            emap[:, (gy + dy) * mw + gx + dx] = _unit(
                                e + 0.3 * _unit(rng.standard_normal(opt.dim)))
                cell = gy * mw + gx
                emap[:, cell] = e
                reg[:, cell] = (cx / STRIDE - gx, cy / STRIDE - gy)
            if not inside or (g.frame, oid) in opt.missing or (g.frame, oid) in opt.hidden:
                continue
            nb = np.array([x, y, x + bw, y + bh]) + opt.box_noise_px * rng.standard_normal(4)
            if opt.box_noise_rel:
                nb = nb + opt.box_noise_rel * np.array([bw, bh, bw, bh]) * rng.standard_normal(4)
            nb[2:] = np.maximum(nb[2:], nb[:2] + 1.0)   # noise never turns a sliver box inside out
            boxes.append(nb)
            scores.append(opt.scores.get((g.frame, oid), opt.score))
            classes.append(cls)
            embs.append(e)
            det_ids.append(oid)
        for _ in range(rng.poisson(opt.clutter_per_frame) if opt.clutter_per_frame else 0):
            bw, bh = rng.uniform(10, 60, 2)          # a false detection: random box and vector
            x, y = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
            boxes.append(np.array([x, y, x + bw, y + bh]))
            scores.append(float(rng.uniform(*opt.clutter_score)))
            classes.append(int(rng.choice(g.classes)) if len(g.classes) else 4)
            embs.append(_unit(rng.standard_normal(opt.dim)).astype(np.float32))
            det_ids.append(-1)
        dets = Detections(np.array(boxes, np.float32).reshape(-1, 4),
                          np.array(scores, np.float32), np.array(classes, np.int32),
                          np.array(embs, np.float32).reshape(-1, opt.dim))
        reid = ReidFrame(np.ascontiguousarray(emap), reg, (mh, mw), STRIDE)
        yield SceneFrame(g, dets, reid, np.array(det_ids, np.int64))


def run(tracker: Tracker, scene: list[SceneFrame], with_reid: bool = True,
        image_hw: tuple[int, int] | None = None) -> list[TrackedObjects]:
    return [tracker.update(s.dets, s.reid if with_reid else None, image_hw) for s in scene]


def assign_gt(scene: list[SceneFrame], outputs: list[TrackedObjects], min_iou: float = 0.5
              ) -> list[dict[int, int]]:
    """Per frame: {gt id: track id} by best IoU >= min_iou (greedy, one-to-one)."""
    result = []
    for s, o in zip(scene, outputs):
        g = s.gt
        gt_xyxy = np.column_stack([g.boxes_xywh[:, :2], g.boxes_xywh[:, :2] + g.boxes_xywh[:, 2:]])
        iou = iou_matrix(gt_xyxy, o.boxes_xyxy)
        iou[g.classes[:, None] != o.classes[None, :]] = 0.0
        m: dict[int, int] = {}
        while iou.size and iou.max() >= min_iou:
            a, b = np.unravel_index(np.argmax(iou), iou.shape)
            m[int(g.ids[a])] = int(o.ids[b])
            iou[a, :] = 0
            iou[:, b] = 0
        result.append(m)
    return result


def track_ids_per_gt(per_frame: list[dict[int, int]]) -> dict[int, set[int]]:
    """gt id -> set of tracker ids it was given (1 element = identity kept throughout)."""
    out: dict[int, set[int]] = {}
    for m in per_frame:
        for g, t in m.items():
            out.setdefault(g, set()).add(t)
    return out


def id_switches(per_frame: list[dict[int, int]]) -> int:
    """Number of times a gt object's assigned tracker id changes between its matched frames."""
    last: dict[int, int] = {}
    n = 0
    for m in per_frame:
        for g, t in m.items():
            if g in last and last[g] != t:
                n += 1
            last[g] = t
    return n


def _unit(x: NDArray[np.floating], axis: int = -1) -> NDArray[np.floating]:
    return x / np.linalg.norm(x, axis=axis, keepdims=True)
