"""Cost matrices of the AMOT association (SPEC §3-4), all (M tracks, N detections).

The paper writes C_AMC(i, j) with i = detection, j = track; here every matrix is laid out
tracks x detections (rows = tracks, as lapjv is called), i.e. the transpose of the paper's
C_AMC. D_f is (M, N) as in the paper, D_b is (N, M) as in the paper.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.tracking.kalman import CHI2_95_4DOF

FloatArray = NDArray[np.floating]


def iou_matrix(boxes_a_xyxy: FloatArray, boxes_b_xyxy: FloatArray) -> NDArray[np.float64]:
    """(M, 4) x (N, 4) image-pixel boxes -> (M, N) IoU in [0, 1]."""
    a = np.asarray(boxes_a_xyxy, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b_xyxy, dtype=np.float64).reshape(-1, 4)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def appearance_cost(track_emb: FloatArray, det_emb: FloatArray) -> NDArray[np.float64]:
    """C_App = max(0, 1 - cos): (M, D) x (N, D) L2-normalised embeddings -> (M, N)."""
    if track_emb.shape[0] == 0 or det_emb.shape[0] == 0:
        return np.zeros((track_emb.shape[0], det_emb.shape[0]))
    cos = np.asarray(track_emb, dtype=np.float32) @ np.asarray(det_emb, dtype=np.float32).T
    return np.maximum(0.0, 1.0 - cos.astype(np.float64))


def pairwise_distance(points_a_px: FloatArray, points_b_px: FloatArray) -> NDArray[np.float64]:
    """Plain Euclidean distances (not squared), (A, 2) x (B, 2) image px -> (A, B) px.

    D_f = pairwise_distance(Q_trk, O_det) (M, N); D_b = pairwise_distance(Q_det, O_trk) (N, M).
    """
    a = np.asarray(points_a_px, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(points_b_px, dtype=np.float64).reshape(-1, 2)
    diff = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.einsum("abk,abk->ab", diff, diff))


def amc_cost(d_forward: FloatArray | None, d_backward: FloatArray | None,
             sigma: float) -> NDArray[np.float64]:
    """C_AMC^T = 1 - exp(-(D_f + D_b^T) / (2 sigma^2)), returned as (M tracks, N dets).

    d_forward: D_f (M, N) px, or None to leave the forward term out.
    d_backward: D_b (N, M) px, or None to leave the backward term out.
    The forward-only / backward-only ablation drops the other term from the sum (the
    exponent is then D_f / (2 sigma^2) alone, same sigma) -- the literal reading of the
    paper's ablation of "forward and backward spatial distance" in the AMC matrix.
    """
    if d_forward is None and d_backward is None:
        raise ValueError("amc_cost needs at least one of the forward/backward distances")
    total = 0.0
    if d_forward is not None:
        total = total + np.asarray(d_forward, dtype=np.float64)
    if d_backward is not None:
        total = total + np.asarray(d_backward, dtype=np.float64).T
    return 1.0 - np.exp(-np.asarray(total) / (2.0 * sigma * sigma))


def unified_cost(c_iou: FloatArray, c_app: FloatArray, c_amc: FloatArray | None,
                 form: int = 1) -> NDArray[np.float64]:
    """Stage-1 cost C_uni (SPEC §4), all (M, N):

    form 1: 1 - (1 - C_AMC * C_IOU) * (1 - C_App)          (the paper's method)
    form 2: 1 - (1 - C_IOU) * (1 - C_AMC * C_App)
    form 3: 1 - (1 - C_AMC * C_IOU) * (1 - C_AMC * C_App)
    c_amc None (AMC off or no ReID map): the stage-1 cost is C_App alone, the baseline cost.
    """
    if form not in (1, 2, 3):
        raise ValueError(f"cost form must be 1, 2 or 3, got {form}")
    if c_amc is None:
        return np.asarray(c_app, dtype=np.float64).copy()
    iou_factor = c_iou if form == 2 else c_amc * c_iou
    app_factor = c_app if form == 1 else c_amc * c_app
    return 1.0 - (1.0 - iou_factor) * (1.0 - app_factor)


def unconfirmed_cost(c_iou: FloatArray, c_amc: FloatArray | None) -> NDArray[np.float64]:
    """Unconfirmed tracks vs high dets: (1 - IoU) * C_AMC, or 1 - IoU without AMC. (M, N)."""
    c = np.asarray(c_iou, dtype=np.float64)
    return c * c_amc if c_amc is not None else c.copy()


def fuse_motion(cost: FloatArray, gating_d2: FloatArray, weight: float = 0.98,
                gate: float = CHI2_95_4DOF) -> NDArray[np.float64]:
    """FairMOT's fuse_motion: inf where the squared Mahalanobis distance exceeds ``gate``,
    then ``weight * cost + (1 - weight) * d2``. (M, N) in and out."""
    d2 = np.asarray(gating_d2, dtype=np.float64)
    out = weight * np.asarray(cost, dtype=np.float64) + (1.0 - weight) * d2
    out[d2 > gate] = np.inf
    return out


def linear_assignment(cost: FloatArray, thresh: float
                      ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Hungarian matching with ``lap.lapjv(cost, extend_cost=True, cost_limit=thresh)``.

    cost: (M, N); non-finite entries can never be matched. Returns (matches (K, 2) of
    (row, col), unmatched rows, unmatched cols), all index arrays into ``cost``.
    """
    import lap

    m, n = cost.shape
    if m == 0 or n == 0:
        return np.zeros((0, 2), np.intp), np.arange(m), np.arange(n)
    c = np.where(np.isfinite(cost), cost, 1e6).astype(np.float64)
    _, x, y = lap.lapjv(c, extend_cost=True, cost_limit=thresh)
    rows = np.flatnonzero(x >= 0)
    matches = np.stack([rows, x[rows]], axis=1).astype(np.intp)
    return matches, np.flatnonzero(x < 0), np.flatnonzero(y < 0)


@dataclass
class Stage1Costs:
    """What stage 1 compared on one frame for one class group (``Tracker.stage1_observer``).

    T track rows x N high-detection columns. Costs are unitless in [0, 1] (``cost`` can hold
    inf where the motion gate is on); distances are image px; None where a term is off.
    """

    frame_id: int
    track_ids: NDArray[np.int64]                 # (T,)
    track_states: NDArray[np.int8]               # (T,) ``TrackState`` values
    det_boxes_xyxy: NDArray[np.float32]          # (N, 4) image px
    c_app: NDArray[np.float64]                   # (T, N)
    c_iou: NDArray[np.float64]                   # (T, N) 1 - IoU(Kalman box, det)
    c_amc: NDArray[np.float64] | None            # (T, N)
    d_forward_px: NDArray[np.float64] | None     # (T, N) D_f
    d_backward_px: NDArray[np.float64] | None    # (N, T) D_b
    cost: NDArray[np.float64]                    # (T, N) what the Hungarian step got
