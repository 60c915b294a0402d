"""Motion-aware Track Continuation (SPEC §5), as one vectorised decision over candidates.

A candidate is a confirmed Tracked track left unmatched by every stage that was updated on
the previous frame and whose state buffer holds >= ``mtc_min_history`` entries ending in
``mtc_consecutive`` consecutive frames (``Track.is_mtc_candidate``). Its Kalman-predicted
box gives c_kf; the peak of cos(E^t, e^{t-1}) (e^{t-1} = the track's current feature, the
same query as the forward AMC direction, so the tracker passes that peak in) gives c_reid.

Outcome per candidate:
  * REMOVE   -- the Kalman box centre is outside the image (needs ``image_hw``);
  * CONTINUE -- ||c_reid - c_kf|| <= lambda px AND max IoU with every current detection (of
    any class and score) < ``overlap_iou``: stays Tracked, its Kalman box is the output;
  * LOST     -- otherwise.
The released code's overlap test always passes (typo); we implement the intended check.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from amot_cli.tracking.costs import iou_matrix

LOST, CONTINUE, REMOVE = 0, 1, 2


def mtc_decide(kalman_boxes_xyxy: NDArray[np.floating], reid_centers_px: NDArray[np.floating],
               det_boxes_xyxy: NDArray[np.floating], lambda_px: float, overlap_iou: float,
               image_hw: tuple[int, int] | None = None) -> NDArray[np.int8]:
    """(K, 4) Kalman boxes, (K, 2) ReID peaks (image px), (N, 4) current detections ->
    (K,) outcome codes LOST / CONTINUE / REMOVE."""
    boxes = np.asarray(kalman_boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    k = boxes.shape[0]
    out = np.full(k, LOST, np.int8)
    if k == 0:
        return out
    c_kf = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    d = np.linalg.norm(np.asarray(reid_centers_px, dtype=np.float64) - c_kf, axis=1)
    ious = iou_matrix(boxes, det_boxes_xyxy)
    max_iou = ious.max(axis=1) if ious.shape[1] else np.zeros(k)
    out[(d <= lambda_px) & (max_iou < overlap_iou)] = CONTINUE
    if image_hw is not None:
        h, w = image_hw
        outside = (c_kf[:, 0] < 0) | (c_kf[:, 0] >= w) | (c_kf[:, 1] < 0) | (c_kf[:, 1] >= h)
        out[outside] = REMOVE
    return out
