"""The one pair sampler: two frames of one sequence -> augmented tensors + FairMOT targets.

Each frame of a pair is letterboxed exactly as the runtime does, then rescaled and cropped
independently (so position is no shortcut for the ReID), and both get the same horizontal flip.
Targets per frame follow FairMOT (CenterNet heatmap per class, box size and sub-cell offset at
each object centre) plus what the cross-frame ReID losses need: an identity key per object that
is the same in both frames of a pair and unique across sequences and sources, the object's box
in feature cells and its class channel (what a GFL head's loss assigns from,
:mod:`export.gfl_loss`), the ignored cells, and which classes the frame's source annotates at
all. Frames 2i and 2i+1 of a batch are a pair.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.model_meta import VISDRONE_CATEGORY
from amot_cli.detect.preprocess import letterbox
from export.data import draw_gaussian, gaussian_radius
from export.datasets import DataSource, LabelledFrame

MAX_OBJECTS = 384


@dataclass(frozen=True)
class SamplerConfig:
    """input_hw: letterbox size (H, W) px; crop_hw: training crop px; scale_range: random rescale
    of the letterboxed frame; max_gap: frames between the two of a pair (1..max_gap);
    min_visibility: an object is a positive if its visibility times the share of its box
    inside the crop reaches this (the evaluation's rule: a synthetic frame's visibility already
    counts the share inside the image, and a crop edge is an image edge); an object below it
    is neither positive nor background -- its cells are ignored where no positive's Gaussian
    lies, as the evaluation ignores it (VOC "difficult"); num_ids: classes of FairMOT's
    identity classifier (labels wrap);
    pad_value: letterbox / crop padding in pixel units (the model's ``amot.pad_value``)."""

    input_hw: tuple[int, int] = (384, 672)
    crop_hw: tuple[int, int] = (256, 448)
    scale_range: tuple[float, float] = (0.8, 1.3)
    max_gap: int = 10
    flip_prob: float = 0.5
    min_visibility: float = 0.25
    stride: int = 4
    num_ids: int = 20000
    pad_value: float = 127.5


class PairSampler:
    """Draw pairs from ``sources`` (chosen with probabilities ``weights``) for a model whose
    ``hm`` channels are ``classes`` (model class names)."""

    def __init__(self, sources: list[DataSource], classes: tuple[str, ...], cfg: SamplerConfig = SamplerConfig(),
                 weights: list[float] | None = None, seed: int = 0) -> None:
        if not sources:
            raise ValueError("PairSampler needs at least one source")
        self.sources, self.classes, self.cfg = sources, classes, cfg
        w = np.asarray(weights if weights is not None else [1.0] * len(sources), np.float64)
        self.p = w / w.sum()
        self.rng = np.random.default_rng(seed)
        self.cat_to_channel = {VISDRONE_CATEGORY.get(name, 11): k for k, name in enumerate(classes)}
        self.keys: dict[tuple[str, int], int] = {}

    def identity_key(self, sequence_key: str, annotation_id: int) -> int:
        """A dense integer per (sequence, annotation id), stable for the sampler's lifetime."""
        k = (sequence_key, int(annotation_id))
        if k not in self.keys:
            self.keys[k] = len(self.keys)
        return self.keys[k]

    def pair(self) -> list[tuple[NDArray[np.float32], dict[str, NDArray]]]:
        """[(image (3, h, w) RGB/255, targets)] x 2 for one pair."""
        src = self.sources[int(self.rng.choice(len(self.sources), p=self.p))]
        a, b = src.pair(self.rng, self.cfg.max_gap)
        flip = bool(self.rng.random() < self.cfg.flip_prob)
        return [self.frame(f, flip) for f in (a, b)]

    def batch(self, pairs: int) -> dict[str, NDArray]:
        """2 * pairs frames stacked: images (2P, 3, h, w) and every target key with a leading 2P."""
        frames = [fr for _ in range(pairs) for fr in self.pair()]
        out = {"images": np.stack([x for x, _ in frames])}
        for k in frames[0][1]:
            out[k] = np.stack([t[k] for _, t in frames])
        return out

    def _transform(self, boxes_xywh: NDArray[np.float64], lb, scale: float, ox: int, oy: int,
                   flip: bool) -> NDArray[np.float64]:
        """Image-px boxes (N, 4) -> crop-px boxes (N, 4) xywh."""
        b = boxes_xywh.astype(np.float64).reshape(-1, 4).copy()
        b[:, :2] = b[:, :2] * lb.ratio + (lb.pad_x, lb.pad_y)
        b[:, 2:] *= lb.ratio
        b = b * scale - (ox, oy, 0, 0)
        if flip:
            b[:, 0] = self.cfg.crop_hw[1] - b[:, 0] - b[:, 2]
        return b

    def frame(self, f: LabelledFrame, flip: bool) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        cfg, rng = self.cfg, self.rng
        boxed, lb = letterbox(f.image_bgr, cfg.input_hw, cfg.pad_value)
        lo, hi = cfg.scale_range
        scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        img = cv2.resize(boxed, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        ch, cw = cfg.crop_hw
        ih, iw = img.shape[:2]
        if ih < ch or iw < cw:
            img = cv2.copyMakeBorder(img, 0, max(0, ch - ih), 0, max(0, cw - iw), cv2.BORDER_CONSTANT,
                                     value=(cfg.pad_value,) * 3)
            ih, iw = img.shape[:2]
        oy, ox = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
        img = img[oy:oy + ch, ox:ox + cw]
        if flip:
            img = img[:, ::-1]
        boxes = self._transform(f.boxes_xywh, lb, scale, ox, oy, flip)
        ignore = self._transform(f.ignore_xywh, lb, scale, ox, oy, flip)
        x = np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1), dtype=np.float32) / 255.0
        return x, self.targets(boxes, f, ignore)

    def targets(self, boxes_xywh: NDArray[np.float64], f: LabelledFrame,
                ignore_xywh: NDArray[np.float64]) -> dict[str, NDArray]:
        """Targets of one crop; boxes in crop px (N, 4) aligned with ``f``'s objects."""
        cfg = self.cfg
        ch, cw = cfg.crop_hw
        s = cfg.stride
        oh, ow = ch // s, cw // s
        n_cls = len(self.classes)
        hm = np.zeros((n_cls, oh, ow), np.float32)
        ign = np.zeros((oh, ow), np.float32)
        for x, y, w, h in ignore_xywh:  # cells whose centre lies in an ignored region
            x1, y1 = max(0, math.ceil(x / s - 0.5)), max(0, math.ceil(y / s - 0.5))
            x2, y2 = min(ow, math.ceil((x + w) / s - 0.5)), min(oh, math.ceil((y + h) / s - 0.5))
            if x2 > x1 and y2 > y1:
                ign[y1:y2, x1:x2] = 1.0
        k_max = MAX_OBJECTS
        ind, mask = np.zeros(k_max, np.int64), np.zeros(k_max, np.float32)
        wh, reg = np.zeros((k_max, 2), np.float32), np.zeros((k_max, 2), np.float32)
        keys, lab = np.full(k_max, -1, np.int64), np.full(k_max, -1, np.int64)
        cls = np.full(k_max, -1, np.int64)
        box_cells = np.zeros((k_max, 4), np.float32)
        n = 0
        unsupervised = np.zeros((oh, ow), bool)  # cells of objects too hidden or cut to be positives
        for (x, y, w, h), cat, oid, vis in zip(boxes_xywh, f.classes, f.ids, f.visibility):
            channel = self.cat_to_channel.get(int(cat))
            x1, y1, x2, y2 = max(x, 0), max(y, 0), min(x + w, cw), min(y + h, ch)
            if channel is None or x2 <= x1 or y2 <= y1 or n >= k_max:
                continue
            if vis * (x2 - x1) * (y2 - y1) < cfg.min_visibility * w * h:
                unsupervised[max(0, math.ceil(y1 / s - 0.5)):math.ceil(y2 / s - 0.5),
                             max(0, math.ceil(x1 / s - 0.5)):math.ceil(x2 / s - 0.5)] = True
                continue
            bw, bh = (x2 - x1) / s, (y2 - y1) / s
            cx, cy = (x1 + x2) / 2 / s, (y1 + y2) / 2 / s
            ix, iy = min(int(cx), ow - 1), min(int(cy), oh - 1)
            if ign[iy, ix]:
                continue
            draw_gaussian(hm[channel], ix, iy, max(0, int(gaussian_radius(math.ceil(bh), math.ceil(bw)))))
            ind[n], mask[n] = iy * ow + ix, 1.0
            wh[n], reg[n] = (bw, bh), (cx - ix, cy - iy)
            keys[n], cls[n] = self.identity_key(f.sequence_key, int(oid)), channel
            lab[n] = keys[n] % cfg.num_ids
            box_cells[n] = (x1 / s, y1 / s, x2 / s, y2 / s)
            n += 1
        ign[unsupervised & (hm.max(axis=0) == 0)] = 1.0
        hm_valid = np.array([VISDRONE_CATEGORY.get(c, 11) in f.categories for c in self.classes], np.float32)
        return {"hm": hm, "hm_valid": hm_valid, "ignore": ign, "ind": ind, "mask": mask, "wh": wh,
                "reg": reg, "ids": lab, "keys": keys, "box_cells": box_cells, "cls": cls}
