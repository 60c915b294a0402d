"""Training batches drawn on the fly from ``amot synth`` scenes (no disk), FairMOT targets.

A pool of live :class:`~amot_cli.synth.SyntheticScene` instances is stepped forward; each sample
is one rendered frame, letterboxed exactly as the runtime does, randomly rescaled and cropped.
Targets follow FairMOT: a CenterNet Gaussian heatmap per class, and at each object centre the
box size (feature cells), the sub-cell offset and an identity label for the ReID classifier.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.model_meta import VISDRONE_CATEGORY
from amot_cli.detect.preprocess import letterbox
from amot_cli.synth import SyntheticScene, get_preset

MAX_OBJECTS = 384


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius (cells) so that a box shifted by it keeps IoU >= ``min_overlap``."""
    a1, b1 = 1, h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1 ** 2 - 4 * a1 * c1)) / 2
    a2, b2 = 4, 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2 ** 2 - 4 * a2 * c2)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def draw_gaussian(heatmap: NDArray[np.float32], cx: int, cy: int, radius: int) -> None:
    """Max-splat a 2D Gaussian (sigma = diameter / 6) centred on cell (cx, cy) into ``heatmap``."""
    d = 2 * radius + 1
    sigma = d / 6
    ys, xs = np.ogrid[-radius:radius + 1, -radius:radius + 1]
    g = np.exp(-(xs * xs + ys * ys) / (2 * sigma * sigma)).astype(np.float32)
    h, w = heatmap.shape
    l, r = min(cx, radius), min(w - cx, radius + 1)
    t, b = min(cy, radius), min(h - cy, radius + 1)
    if l + r <= 0 or t + b <= 0:
        return
    patch = heatmap[cy - t:cy + b, cx - l:cx + r]
    np.maximum(patch, g[radius - t:radius + b, radius - l:radius + r], out=patch)


@dataclass
class Batch:
    images: NDArray[np.float32]   # (B, 3, H, W) RGB / 255
    hm: NDArray[np.float32]       # (B, C, H/4, W/4)
    ind: NDArray[np.int64]        # (B, K) flat centre cell
    mask: NDArray[np.float32]     # (B, K) 1 where an object is
    wh: NDArray[np.float32]       # (B, K, 2) cells
    reg: NDArray[np.float32]      # (B, K, 2)
    ids: NDArray[np.int64]        # (B, K) identity label, -1 none


class SynthStream:
    """Endless training samples. ``classes``: model class names in ``hm`` channel order."""

    def __init__(self, seed: int, classes: tuple[str, ...], input_hw: tuple[int, int] = (384, 672),
                 crop_hw: tuple[int, int] = (256, 448), pool: int = 8, frames_per_scene: int = 240,
                 presets: dict[str, float] | None = None, num_ids: int = 20000, stride: int = 4) -> None:
        self.rng = np.random.default_rng(seed)
        self.classes, self.input_hw, self.crop_hw, self.stride = classes, input_hw, crop_hw, stride
        self.cat_to_channel = {VISDRONE_CATEGORY[name]: k for k, name in enumerate(classes)}
        self.presets = presets or {"uav": 0.6, "hard": 0.25, "easy": 0.15}
        self.frames_per_scene, self.num_ids = frames_per_scene, num_ids
        self.id_labels: dict[tuple[int, int], int] = {}
        self.scene_uid = 0
        self.scenes = [self._new_scene() for _ in range(pool)]

    def _new_scene(self) -> list:
        names = list(self.presets)
        p = np.array([self.presets[n] for n in names])
        cfg = get_preset(str(self.rng.choice(names, p=p / p.sum())))
        self.scene_uid += 1
        scene = SyntheticScene(cfg, int(self.rng.integers(2**31)), (1280, 720))
        return [scene, 0, self.scene_uid]

    def _frame(self):
        k = int(self.rng.integers(len(self.scenes)))
        entry = self.scenes[k]
        if entry[1] >= self.frames_per_scene:
            entry = self.scenes[k] = self._new_scene()
        scene = entry[0]
        for _ in range(int(self.rng.integers(0, 4))):
            scene.next_frame(render=False)
        f = scene.next_frame(render=True)
        entry[1] += 1
        if self.rng.random() < 0.7:  # what a JPEG-compressed video frame looks like
            ok, buf = cv2.imencode(".jpg", f.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(self.rng.integers(55, 96))])
            f.image_bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return f, entry[2]

    def sample(self) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        f, uid = self._frame()
        boxed, lb = letterbox(f.image_bgr, self.input_hw)
        scale = float(np.exp(self.rng.uniform(np.log(0.8), np.log(1.3))))
        img = cv2.resize(boxed, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        ch, cw = self.crop_hw
        ih, iw = img.shape[:2]
        if ih < ch or iw < cw:
            img = cv2.copyMakeBorder(img, 0, max(0, ch - ih), 0, max(0, cw - iw), cv2.BORDER_CONSTANT,
                                     value=(127.5, 127.5, 127.5))
            ih, iw = img.shape[:2]
        oy, ox = int(self.rng.integers(0, ih - ch + 1)), int(self.rng.integers(0, iw - cw + 1))
        img = img[oy:oy + ch, ox:ox + cw]
        boxes = f.boxes_xywh.astype(np.float64).copy()
        boxes[:, :2] = boxes[:, :2] * lb.ratio + (lb.pad_x, lb.pad_y)
        boxes[:, 2:] *= lb.ratio
        boxes = boxes * scale - (ox, oy, 0, 0)
        flip = self.rng.random() < 0.5
        if flip:
            img = img[:, ::-1]
            boxes[:, 0] = cw - boxes[:, 0] - boxes[:, 2]
        targets = self._targets(boxes, f.classes, f.ids, f.visibility, uid)
        x = np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1), dtype=np.float32) / 255.0
        return x, targets

    def _targets(self, boxes_xywh, classes, ids, visibility, uid) -> dict[str, NDArray]:
        ch, cw = self.crop_hw
        oh, ow = ch // self.stride, cw // self.stride
        hm = np.zeros((len(self.classes), oh, ow), np.float32)
        ind = np.zeros(MAX_OBJECTS, np.int64)
        mask = np.zeros(MAX_OBJECTS, np.float32)
        wh = np.zeros((MAX_OBJECTS, 2), np.float32)
        reg = np.zeros((MAX_OBJECTS, 2), np.float32)
        lab = np.full(MAX_OBJECTS, -1, np.int64)
        n = 0
        for (x, y, w, h), cat, oid, vis in zip(boxes_xywh, classes, ids, visibility):
            channel = self.cat_to_channel.get(int(cat))
            x1, y1, x2, y2 = max(x, 0), max(y, 0), min(x + w, cw), min(y + h, ch)
            if channel is None or x2 <= x1 or y2 <= y1 or vis < 0.25:
                continue
            if (x2 - x1) * (y2 - y1) < 0.5 * w * h or n >= MAX_OBJECTS:
                continue
            bw, bh = (x2 - x1) / self.stride, (y2 - y1) / self.stride
            cx, cy = (x1 + x2) / 2 / self.stride, (y1 + y2) / 2 / self.stride
            ix, iy = min(int(cx), ow - 1), min(int(cy), oh - 1)
            draw_gaussian(hm[channel], ix, iy, max(0, int(gaussian_radius(math.ceil(bh), math.ceil(bw)))))
            ind[n], mask[n] = iy * ow + ix, 1.0
            wh[n], reg[n] = (bw, bh), (cx - ix, cy - iy)
            key = (uid, int(oid))
            if key not in self.id_labels:
                self.id_labels[key] = len(self.id_labels) % self.num_ids
            lab[n] = self.id_labels[key]
            n += 1
        return {"hm": hm, "ind": ind, "mask": mask, "wh": wh, "reg": reg, "ids": lab}

    def batch(self, size: int) -> Batch:
        xs, ts = zip(*(self.sample() for _ in range(size)))
        return Batch(np.stack(xs), *(np.stack([t[k] for t in ts]) for k in ("hm", "ind", "mask", "wh", "reg", "ids")))
