"""Detection average precision at IoU 0.5 (AP50), per class, VOC all-point interpolation.

``APAccumulator(iou_threshold=0.75)`` gives AP75, and :meth:`APAccumulator.mean_iou_above` the
mean IoU of the true positives above a score: how tight the boxes are, which AP50 does not see
(HOTA's DetA and LocA do).

Used to validate detection models on synthetic ground truth. Ground-truth rows whose flag
(conf column) is 0 are "difficult": a detection matched to one counts neither as a true nor
a false positive, and they are not in the recall denominator (PASCAL VOC's rule).

An AP over a size range (COCO's ``areaRng``) marks the objects outside the range difficult and
passes ``det_ignored`` for the detections outside it: such a detection counts neither way when
it matches no counted object, so the boxes put on the objects left out are not false positives.
The matching stays VOC's (each detection takes the free object of highest IoU, difficult ones
included), where COCO prefers counted objects; the two differ only when a detection overlaps
a counted and a left-out object both by at least the IoU threshold.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


def iou_xyxy(a: NDArray[np.floating], b: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, 4) x (M, 4) boxes x1 y1 x2 y2 -> (N, M) IoU."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ix1, iy1 = np.maximum(a[:, None, 0], b[None, :, 0]), np.maximum(a[:, None, 1], b[None, :, 1])
    ix2, iy2 = np.minimum(a[:, None, 2], b[None, :, 2]), np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12)


def average_precision(recall: NDArray[np.float64], precision: NDArray[np.float64]) -> float:
    """Area under the monotone precision envelope (VOC 2010+ all-point interpolation)."""
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    idx = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[idx + 1] - r[idx]) * p[idx + 1]))


@dataclass
class APAccumulator:
    """Feed frames with :meth:`add`; read per-class AP50 with :meth:`result`."""

    iou_threshold: float = 0.5
    _scores: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    _tp: dict[int, list[int]] = field(default_factory=lambda: defaultdict(list))  # 1 TP, 0 FP, -1 ignored
    _num_gt: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    _iou: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))  # matched IoU, 0 if none

    def add(self, det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult,
            det_ignored=None) -> None:
        """One frame. det_*: (N, 4), (N,), (N,); gt_*: (M, 4), (M,), (M,) bool. det_ignored (N,)
        bool or None: detections that are ignored, not false positives, when they match no object."""
        det_xyxy, gt_xyxy = np.asarray(det_xyxy).reshape(-1, 4), np.asarray(gt_xyxy).reshape(-1, 4)
        unmatched = (np.zeros(len(det_xyxy), np.int64) if det_ignored is None
                     else -np.asarray(det_ignored, bool).astype(np.int64))   # 0 false positive, -1 ignored
        for cls in np.union1d(np.unique(det_classes), np.unique(gt_classes)).tolist():
            d = np.flatnonzero(np.asarray(det_classes) == cls)
            g = np.flatnonzero(np.asarray(gt_classes) == cls)
            difficult = np.asarray(gt_difficult, bool)[g]
            self._num_gt[cls] += int((~difficult).sum())
            d = d[np.argsort(-np.asarray(det_scores)[d], kind="stable")]
            taken = np.zeros(len(g), bool)
            ious = iou_xyxy(det_xyxy[d], gt_xyxy[g]) if len(g) else np.zeros((len(d), 0))
            for k, di in enumerate(d):
                self._scores[cls].append(float(det_scores[di]))
                if ious.shape[1] == 0:
                    self._tp[cls].append(int(unmatched[di]))
                    self._iou[cls].append(0.0)
                    continue
                cand = np.where(taken, -1.0, ious[k])
                j = int(np.argmax(cand))
                if cand[j] >= self.iou_threshold:
                    taken[j] = True
                    self._tp[cls].append(-1 if difficult[j] else 1)
                    self._iou[cls].append(float(cand[j]))
                else:
                    self._tp[cls].append(int(unmatched[di]))
                    self._iou[cls].append(0.0)

    def counts_above(self, cls: int, min_score: float) -> tuple[int, int, int]:
        """(true positives, false positives, non-difficult objects) of class ``cls`` counting only
        the detections scored above ``min_score``. The matching is greedy in score order, so the
        matches of the detections above any threshold are those they had in the full matching."""
        scores, tp = np.asarray(self._scores[cls]), np.asarray(self._tp[cls])
        above = tp[scores > min_score]
        return int((above == 1).sum()), int((above == 0).sum()), self._num_gt[cls]

    def mean_iou_above(self, cls: int, min_score: float) -> float | None:
        """Mean IoU with their objects of the true positives of class ``cls`` scored above
        ``min_score`` (None if there are none); every one is at least ``iou_threshold``."""
        scores, tp, iou = (np.asarray(x) for x in (self._scores[cls], self._tp[cls], self._iou[cls]))
        hit = (tp == 1) & (scores > min_score)
        return float(iou[hit].mean()) if hit.any() else None

    def result(self) -> dict[int, float]:
        """Class id -> AP50 (classes without non-difficult ground truth are left out)."""
        out = {}
        for cls, n_gt in self._num_gt.items():
            if n_gt == 0:
                continue
            scores = np.asarray(self._scores[cls])
            tp = np.asarray(self._tp[cls])
            order = np.argsort(-scores, kind="stable")
            tp = tp[order]
            tp = tp[tp >= 0]
            ctp = np.cumsum(tp == 1)
            cfp = np.cumsum(tp == 0)
            recall = ctp / n_gt
            precision = ctp / np.maximum(ctp + cfp, 1)
            out[cls] = average_precision(recall, precision)
        return out
