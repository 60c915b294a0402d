"""Evaluation rules of each ``--format``: which gt and prediction rows are evaluated, per class.

* ``mot`` -- TrackEval's MOTChallenge rules with preprocessing off (as for MOT15): gt rows
  whose conf flag (truncated to int, as TrackEval) is 0 are dropped; all classes together.
* ``mot17`` -- TrackEval's MOT17 preprocessing: predictions must be class 1; per frame,
  predictions matched (Hungarian on IoU >= 0.5 against all gt) to a distractor gt
  (classes 2, 7, 8, 12) are removed; then only class-1 gt with a non-zero flag is kept.
* ``visdrone`` -- ignored regions are gt rows of category 0 or 11; a gt or prediction box
  whose intersection with one ignored region of its frame covers >= 50 % of its own area is
  dropped from both sides (continuous coordinates, per region; the Matlab toolkit rasterises
  the union of the regions, which differs only where regions overlap); gt rows with score
  flag 0 are dropped; each of the five evaluated classes (VisDrone ids 1, 4, 5, 6, 9) is then
  evaluated on its own rows only (a prediction can only match gt of its class). Classes are
  combined as TrackEval's ``COMBINED``/``cls_comb_det_av`` (counts summed over classes) and,
  additionally, as the class average.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from amot_cli.detect.model_meta import EVAL_CLASSES, VISDRONE_CATEGORY
from amot_cli.errors import InputFormatError
from amot_cli.io.mot_text import MotTable
from amot_cli.metrics.seqdata import EPS, box_ioa, box_iou, frame_slices

FORMATS = ("mot", "mot17", "visdrone")
MOT17_DISTRACTORS = (2, 7, 8, 12)  # person_on_vehicle, static_person, distractor, reflection
MOT17_VALID_CLASSES = tuple(range(1, 14))
VISDRONE_IGNORED = (0, 11)
VISDRONE_EVAL_IDS = {name: VISDRONE_CATEGORY[name] for name in EVAL_CLASSES}
IGNORE_COVERAGE = 0.5

ClassView = tuple[str, MotTable, MotTable]  # (class name, gt rows, prediction rows)


def class_names(fmt: str) -> tuple[str, ...]:
    """Names of the evaluated classes of a format ("all" = class-agnostic)."""
    return {"mot": ("all",), "mot17": ("pedestrian",), "visdrone": EVAL_CLASSES}[fmt]


def _flag_kept(table: MotTable) -> NDArray[np.bool_]:
    """Gt rows whose conf/score flag, truncated to int like TrackEval, is non-zero."""
    return np.trunc(table.scores.astype(np.float64)) != 0


def class_views(gt: MotTable, pred: MotTable, fmt: str, pred_source: str = "prediction",
                gt_source: str = "gt") -> list[ClassView]:
    """Split one sequence into the (class, gt, prediction) views evaluated under ``fmt``."""
    if fmt == "mot":
        return [("all", gt.select(_flag_kept(gt)), pred)]
    if fmt == "mot17":
        return [("pedestrian", *_mot17(gt, pred, gt_source, pred_source))]
    if fmt == "visdrone":
        gt_kept, pred_kept = _visdrone_drop_ignored(gt, pred)
        return [(name, gt_kept.select(gt_kept.classes == cid), pred_kept.select(pred_kept.classes == cid))
                for name, cid in VISDRONE_EVAL_IDS.items()]
    raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def _mot17(gt: MotTable, pred: MotTable, gt_source: str, pred_source: str
           ) -> tuple[MotTable, MotTable]:
    if len(pred) and int(pred.classes.max()) > 1:
        raise InputFormatError(f"{pred_source}: MOT17 evaluation is for pedestrians only, "
                               f"found class {int(pred.classes.max())}")
    invalid = np.setdiff1d(np.unique(gt.classes), MOT17_VALID_CLASSES)
    if invalid.size:
        raise InputFormatError(f"{gt_source}: invalid MOT17 classes {invalid.tolist()} "
                               "(use --format mot to evaluate without MOT17 preprocessing)")
    n_frames = int(max(gt.frames.max(initial=0), pred.frames.max(initial=0)))
    gt_order, gt_starts = frame_slices(gt.frames, n_frames)
    pr_order, pr_starts = frame_slices(pred.frames, n_frames)
    remove = np.zeros(len(pred), bool)
    for t in range(n_frames):
        g = gt_order[gt_starts[t]:gt_starts[t + 1]]
        p = pr_order[pr_starts[t]:pr_starts[t + 1]]
        if g.size == 0 or p.size == 0:
            continue
        score = box_iou(gt.boxes_xywh[g], pred.boxes_xywh[p])
        score[score < 0.5 - EPS] = 0
        rows, cols = linear_sum_assignment(-score)
        matched = score[rows, cols] > 0 + EPS
        rows, cols = rows[matched], cols[matched]
        remove[p[cols[np.isin(gt.classes[g[rows]], MOT17_DISTRACTORS)]]] = True
    gt_keep = _flag_kept(gt) & (gt.classes == 1)
    return gt.select(gt_keep), pred.select(~remove)


def boxes_inside_regions(boxes_xywh: NDArray[np.floating], regions_xywh: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N,) True where a box (N, 4) xywh px is >= 50 % inside one of the regions (K, 4) xywh px:
    the ``visdrone`` ignored-region rule, for one frame."""
    if not len(boxes_xywh) or not len(regions_xywh):
        return np.zeros(len(boxes_xywh), bool)
    return box_ioa(np.asarray(boxes_xywh, np.float64), np.asarray(regions_xywh, np.float64)).max(axis=1) \
        >= IGNORE_COVERAGE


def kept_outside_regions(det_xyxy: NDArray[np.floating], gt_xywh: NDArray[np.floating],
                         regions_xywh: NDArray[np.floating]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """One frame's (detections kept (N,), ground truth kept (M,)) for a detection AP: those not
    >= 50 % inside an ignored region (``boxes_inside_regions``). det_xyxy (N, 4) px, gt_xywh
    (M, 4) px, regions_xywh (K, 4) px."""
    det = np.asarray(det_xyxy, np.float64).reshape(-1, 4)
    regions = np.asarray(regions_xywh, np.float64).reshape(-1, 4)
    return (~boxes_inside_regions(np.c_[det[:, :2], det[:, 2:] - det[:, :2]], regions),
            ~boxes_inside_regions(np.asarray(gt_xywh, np.float64).reshape(-1, 4), regions))


def inside_ignored(table: MotTable, regions: MotTable) -> NDArray[np.bool_]:
    """(N,) True where a box is >= 50 % inside one ignored region of the same frame."""
    out = np.zeros(len(table), bool)
    if len(regions) == 0 or len(table) == 0:
        return out
    n_frames = int(max(table.frames.max(), regions.frames.max()))
    row_order, row_starts = frame_slices(table.frames, n_frames)
    reg_order, reg_starts = frame_slices(regions.frames, n_frames)
    for t in np.unique(regions.frames) - 1:
        rows = row_order[row_starts[t]:row_starts[t + 1]]
        regs = reg_order[reg_starts[t]:reg_starts[t + 1]]
        if rows.size:
            out[rows] = boxes_inside_regions(table.boxes_xywh[rows], regions.boxes_xywh[regs])
    return out


def _visdrone_drop_ignored(gt: MotTable, pred: MotTable) -> tuple[MotTable, MotTable]:
    """Gt (flag != 0, not an ignored region) and predictions with ignored-region boxes removed."""
    is_region = np.isin(gt.classes, VISDRONE_IGNORED)
    regions = gt.select(is_region)
    gt_keep = ~is_region & _flag_kept(gt)
    gt_kept = gt.select(gt_keep)
    gt_kept = gt_kept.select(~inside_ignored(gt_kept, regions))
    return gt_kept, pred.select(~inside_ignored(pred, regions))
