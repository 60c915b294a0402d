"""How well a model's ``id`` map lets AMC find each object again (NumPy only).

For every object visible in frame t and in frame t + gap (ground truth), take the unit
embedding at its centre cell in t and

- **self-localisation**: search it over the *whole* ``id`` map of t + gap (exactly AMC's
  forward query); a hit when the best cell's rectangle overlaps the object's box in t + gap;
- **identity accuracy**: compare it with the centre-cell embeddings of every object visible
  in t + gap; a hit when the most similar one is the same identity.

Boxes enter in feature cells of the letterboxed input (``image px * ratio + pad``, / stride).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.preprocess import Letterbox


def boxes_to_cells(boxes_xywh: NDArray[np.floating], lb: Letterbox, stride: int) -> NDArray[np.float64]:
    """(N, 4) image-px x, y, w, h -> (N, 4) x1, y1, x2, y2 in feature cells."""
    b = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    x1 = (b[:, 0] * lb.ratio + lb.pad_x) / stride
    y1 = (b[:, 1] * lb.ratio + lb.pad_y) / stride
    return np.stack([x1, y1, x1 + b[:, 2] * lb.ratio / stride, y1 + b[:, 3] * lb.ratio / stride], 1)


@dataclass
class _Frame:
    unit_map_dc: NDArray[np.float32]  # (D, H*W) unit columns
    hw: tuple[int, int]
    cells_xyxy: NDArray[np.float64]   # (N, 4)
    ids: NDArray[np.int64]            # (N,)
    centre_idx: NDArray[np.int64]     # (N,) flat centre cell


@dataclass
class ReidAccumulator:
    """Feed the frames of each sequence in order with :meth:`add`, call :meth:`end_sequence`
    between sequences, read :meth:`result`."""

    gaps: tuple[int, ...] = (1, 3)
    _buf: deque = field(default_factory=deque)
    _n: dict[int, int] = field(default_factory=dict)
    _loc: dict[int, int] = field(default_factory=dict)
    _idh: dict[int, int] = field(default_factory=dict)

    def add(self, id_map_dhw: NDArray[np.float32], cells_xyxy: NDArray[np.floating], ids: NDArray[np.integer]) -> None:
        """One frame: id_map_dhw (D, H, W) raw or unit; cells_xyxy (N, 4) boxes in feature cells
        of the objects that count as visible; ids (N,) their identities."""
        d, h, w = id_map_dhw.shape
        flat = np.asarray(id_map_dhw, np.float32).reshape(d, h * w)
        unit = flat / np.maximum(np.linalg.norm(flat, axis=0, keepdims=True), 1e-12)
        c = np.asarray(cells_xyxy, np.float64).reshape(-1, 4)
        cx = np.clip(((c[:, 0] + c[:, 2]) / 2).astype(np.int64), 0, w - 1)
        cy = np.clip(((c[:, 1] + c[:, 3]) / 2).astype(np.int64), 0, h - 1)
        cur = _Frame(unit, (h, w), c, np.asarray(ids, np.int64), cy * w + cx)
        self._buf.append(cur)
        while len(self._buf) > max(self.gaps) + 1:
            self._buf.popleft()
        for g in self.gaps:
            if len(self._buf) > g:
                self._score(self._buf[-1 - g], cur, g)

    def end_sequence(self) -> None:
        self._buf.clear()

    def _score(self, a: _Frame, b: _Frame, gap: int) -> None:
        common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
        if len(common) == 0:
            return
        q = a.unit_map_dc[:, a.centre_idx[ia]].T                     # (M, D)
        best = np.argmax(q @ b.unit_map_dc, axis=1)                   # (M,) flat cell of t + gap
        by, bx = np.divmod(best, b.hw[1])
        box = b.cells_xyxy[ib]
        loc = (bx < box[:, 2]) & (bx + 1 > box[:, 0]) & (by < box[:, 3]) & (by + 1 > box[:, 1])
        nearest = np.argmax(q @ b.unit_map_dc[:, b.centre_idx], axis=1)
        idh = b.ids[nearest] == common
        self._n[gap] = self._n.get(gap, 0) + len(common)
        self._loc[gap] = self._loc.get(gap, 0) + int(loc.sum())
        self._idh[gap] = self._idh.get(gap, 0) + int(idh.sum())

    def result(self) -> dict[int, dict[str, float]]:
        """gap -> {"self_localisation", "identity_accuracy", "queries"}."""
        return {g: {"self_localisation": self._loc[g] / self._n[g], "identity_accuracy": self._idh[g] / self._n[g],
                    "queries": float(self._n[g])} for g in self.gaps if self._n.get(g)}


@dataclass
class EvalFrame:
    """A frame with ground truth: image_bgr (H, W, 3); boxes_xywh (N, 4) px; ids, classes (N,)
    (VisDrone ids); visible (N,) bool (the rest is 'difficult' for AP and left out of the ReID
    measure); ignore_xywh (K, 4) px: detections centred there are dropped."""

    image_bgr: NDArray[np.uint8]
    boxes_xywh: NDArray[np.float64]
    ids: NDArray[np.int64]
    classes: NDArray[np.int64]
    visible: NDArray[np.bool_]
    ignore_xywh: NDArray[np.float64]


class ModelEvaluator:
    """AP50 per class and the ReID measures of one model. ``run(tensor (1, 3, H, W)) ->
    outputs`` is the network (contract outputs, NumPy); ``meta`` its :class:`ModelMeta`.
    Feed whole sequences (frames in order) with :meth:`add_sequence`."""

    def __init__(self, run, meta, gaps: tuple[int, ...] = (1, 3)) -> None:
        from amot_cli.metrics.detection import APAccumulator

        self.run, self.meta = run, meta
        self.ap, self.reid = APAccumulator(), ReidAccumulator(gaps)

    def add_sequence(self, frames) -> None:
        """frames: iterable of :class:`EvalFrame`."""
        from amot_cli.detect.heads import family
        from amot_cli.detect.preprocess import preprocess
        from amot_cli.metrics.preprocess import kept_outside_regions

        for f in frames:
            tensor, lb = preprocess(f.image_bgr, self.meta)
            out = self.run(tensor)
            dets, frame = family(self.meta).decode(out, self.meta, lb, f.image_bgr.shape[:2], min_score=0.05)
            boxes = dets.boxes_xyxy
            gt = np.asarray(f.boxes_xywh, np.float64).reshape(-1, 4)
            # the tracking evaluation's rule (``visdrone``): ground truth and detections >= 50 %
            # inside an ignored region count neither way
            keep, gt_keep = kept_outside_regions(boxes, gt, f.ignore_xywh)
            self.ap.add(boxes[keep], dets.scores[keep], dets.classes[keep],
                        np.c_[gt[gt_keep, :2], gt[gt_keep, :2] + gt[gt_keep, 2:]],
                        np.asarray(f.classes)[gt_keep], ~np.asarray(f.visible, bool)[gt_keep])
            vis = np.asarray(f.visible, bool)
            # the decoder's unit map (it normalises the ``id`` output in place), as the tracker sees it
            id_map = frame.reid_map_dhw.reshape(-1, *frame.map_hw) if frame is not None else out["id"][0]
            self.reid.add(id_map, boxes_to_cells(gt[vis], lb, self.meta.stride), np.asarray(f.ids)[vis])
        self.reid.end_sequence()

    def result(self) -> dict:
        """{"ap50": {class name: AP50}, "reid": {gap: {self_localisation, identity_accuracy, queries}}}."""
        from amot_cli.detect.model_meta import VISDRONE_NAME

        aps = {VISDRONE_NAME.get(c, str(c)): round(v, 4) for c, v in sorted(self.ap.result().items())}
        return {"ap50": aps, "reid": {g: {k: round(v, 4) for k, v in r.items()} for g, r in self.reid.result().items()}}
