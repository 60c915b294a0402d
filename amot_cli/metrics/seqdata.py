"""Per-sequence evaluation input: detections grouped by frame, IoUs, contiguous ids.

This is the structure TrackEval's metrics consume (its preprocessed ``data`` dict), built the
same way so that Hungarian tie-breaking and id order match TrackEval exactly:

* rows of a frame keep their file order;
* ids are relabelled to ``0..num_ids-1`` in increasing order of the original ids;
* similarity is TrackEval's xywh box IoU, in float64.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import InputFormatError
from amot_cli.io.mot_text import MotTable

EPS = float(np.finfo("float").eps)


@dataclass
class SeqData:
    """One sequence (and one class) ready for the metrics.

    Attributes:
        num_timesteps: number of frames T of the sequence.
        gt_ids, tracker_ids: T arrays (n_gt_t,) / (n_trk_t,) int64 of contiguous ids.
        similarity: T arrays (n_gt_t, n_trk_t) float64 IoU between gt and tracker boxes.
        num_gt_ids, num_tracker_ids: number of distinct ids on each side.
        num_gt_dets, num_tracker_dets: number of boxes on each side.
    """

    num_timesteps: int
    gt_ids: list[NDArray[np.int64]]
    tracker_ids: list[NDArray[np.int64]]
    similarity: list[NDArray[np.float64]]
    num_gt_ids: int
    num_tracker_ids: int
    num_gt_dets: int
    num_tracker_dets: int


def box_iou(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """IoU of xywh boxes (A, 4) x (B, 4) -> (A, B), with TrackEval's float operations.

    Zero-area boxes have IoU 0 with everything.
    """
    a = _corners(boxes_a)
    b = _corners(boxes_b)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.maximum(hi[..., 0] - lo[..., 0], 0) * np.maximum(hi[..., 1] - lo[..., 1], 0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    inter[area_a <= EPS, :] = 0
    inter[:, area_b <= EPS] = 0
    inter[union <= EPS] = 0
    union[union <= EPS] = 1
    return inter / union


def box_ioa(boxes: NDArray[np.floating], regions: NDArray[np.floating]) -> NDArray[np.float64]:
    """Intersection over the area of each box: (A, 4) x (R, 4) xywh -> (A, R); 0 for empty boxes."""
    a = _corners(boxes)
    r = _corners(regions)
    lo = np.maximum(a[:, None, :2], r[None, :, :2])
    hi = np.minimum(a[:, None, 2:], r[None, :, 2:])
    inter = np.maximum(hi[..., 0] - lo[..., 0], 0) * np.maximum(hi[..., 1] - lo[..., 1], 0)
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    out = np.zeros_like(inter)
    valid = area > EPS
    out[valid] = inter[valid] / area[valid, None]
    return out


def _corners(boxes_xywh: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, 4) xywh -> (N, 4) x0, y0, x1, y1 in float64."""
    out = np.array(boxes_xywh, dtype=np.float64).reshape(-1, 4)
    out[:, 2] += out[:, 0]
    out[:, 3] += out[:, 1]
    return out


def frame_slices(frames: NDArray[np.integer], num_timesteps: int) -> tuple[NDArray[np.int64],
                                                                         NDArray[np.int64]]:
    """Stable frame order and the start offsets of frames 1..T.

    Returns ``order`` (N,) and ``starts`` (T+1,): rows of frame t+1 are
    ``order[starts[t]:starts[t+1]]``, in file order.
    """
    order = np.argsort(frames, kind="stable")
    starts = np.searchsorted(frames[order], np.arange(1, num_timesteps + 2), side="left")
    return order, starts


def _relabel(ids: NDArray[np.integer]) -> tuple[NDArray[np.int64], int]:
    """Map ids to 0..K-1 in increasing order of the original value."""
    unique = np.unique(ids)
    return np.searchsorted(unique, ids).astype(np.int64), int(unique.size)


def _check_unique(frames: NDArray[np.integer], ids: NDArray[np.integer], source: str) -> None:
    """Raise if an id appears twice in one frame (TrackEval refuses such input too)."""
    if frames.size == 0:
        return
    keys = frames.astype(np.int64) * (1 << 32) + (ids.astype(np.int64) & 0xFFFFFFFF)
    unique, counts = np.unique(keys, return_counts=True)
    if (counts > 1).any():
        key = int(unique[np.argmax(counts > 1)])
        frame, obj = key >> 32, int(np.int32(np.uint32(key & 0xFFFFFFFF)))
        raise InputFormatError(f"{source}: frame {frame} has id {obj} more than once")


def build_seq_data(gt: MotTable, pred: MotTable, num_timesteps: int,
                   gt_source: str = "gt", pred_source: str = "prediction") -> SeqData:
    """Group already-filtered gt and prediction rows into a :class:`SeqData`.

    Frames must lie in ``1..num_timesteps``; ids must be unique within each frame.
    """
    for table, source in ((gt, gt_source), (pred, pred_source)):
        if len(table) and int(table.frames.max()) > num_timesteps:
            raise InputFormatError(
                f"{source}: frame {int(table.frames.max())} is beyond the sequence length "
                f"{num_timesteps}")
        _check_unique(table.frames, table.ids, source)
    gt_cid, num_gt_ids = _relabel(gt.ids)
    trk_cid, num_trk_ids = _relabel(pred.ids)
    gt_order, gt_starts = frame_slices(gt.frames, num_timesteps)
    trk_order, trk_starts = frame_slices(pred.frames, num_timesteps)
    gt_ids, trk_ids, sims = [], [], []
    for t in range(num_timesteps):
        g = gt_order[gt_starts[t]:gt_starts[t + 1]]
        p = trk_order[trk_starts[t]:trk_starts[t + 1]]
        gt_ids.append(gt_cid[g])
        trk_ids.append(trk_cid[p])
        sims.append(box_iou(gt.boxes_xywh[g], pred.boxes_xywh[p]))
    return SeqData(num_timesteps=num_timesteps, gt_ids=gt_ids, tracker_ids=trk_ids,
                   similarity=sims, num_gt_ids=num_gt_ids, num_tracker_ids=num_trk_ids,
                   num_gt_dets=len(gt), num_tracker_dets=len(pred))


def sum_fields(results: list[dict], fields: tuple[str, ...], into: dict) -> dict:
    """``into[f] = sum of r[f]`` over ``results`` for each count field ``f`` (sequence or
    detection-averaged class combination); returns ``into``."""
    for field in fields:
        into[field] = sum(r[field] for r in results)
    return into


def average_fields(used: list[dict], count_fields: tuple[str, ...], float_fields: tuple[str, ...],
                   into: dict) -> dict:
    """Class-averaged combination (TrackEval's ``combine_classes_class_averaged``): counts summed,
    scores averaged over the ``used`` classes (NaN when none); returns ``into``."""
    sum_fields(used, count_fields, into)
    for field in float_fields:
        into[field] = float(np.mean([r[field] for r in used])) if used else float("nan")
    return into
