"""Steps shared by the head decoders (NumPy + OpenCV).

Anchor-free families (``gfl``, ``yolo``) run: :func:`select_candidates` (best kept class per
prior, score > min_score, top-k before NMS) -> the family's box decode (input px) ->
:func:`finish` (class-aware NMS per VisDrone category, top-k after NMS, letterbox back to
image px, clipping, and each detection's embedding from the ``id`` map when there is one).
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from amot_cli.detect.model_meta import DROPPED, ModelMeta
from amot_cli.detect.preprocess import Letterbox
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError

#: candidates kept before NMS (NanoDet's ``nms_pre``); after NMS the detector's ``top_k``.
PRE_NMS_TOP_K = 1000


def normalise_columns(reid_dn: NDArray[np.float32]) -> NDArray[np.float32]:
    """(D, N) -> (D, N) with unit-L2 columns (zero columns stay zero), in place on float32."""
    norms = np.sqrt(np.einsum("dn,dn->n", reid_dn, reid_dn))
    np.maximum(norms, 1e-12, out=norms)
    reid_dn /= norms
    return reid_dn


def unit_columns(reid_dn: NDArray[np.floating], in_place: bool = False) -> NDArray[np.float32]:
    """(D, N) -> (D, N) float32 with unit-L2 columns (zero columns stay zero): the same numbers
    as ``normalise_columns(np.array(reid_dn, np.float32))``. A new array, or with ``in_place``
    ``reid_dn`` itself when it is a writeable C-contiguous float32 array (a network output the
    caller is done with: no 5 MB allocation and its page faults per frame)."""
    x = np.asarray(reid_dn, dtype=np.float32)
    norms = np.sqrt(np.einsum("dn,dn->n", x, x))
    np.maximum(norms, 1e-12, out=norms)
    if in_place and x is reid_dn and x.flags.writeable and x.flags.c_contiguous:
        return np.divide(x, norms, out=x)
    return np.divide(x, norms, dtype=np.float32)


def sigmoid(x: NDArray[np.floating]) -> NDArray[np.float32]:
    """Elementwise logistic function (SciPy's overflow-free ``expit``), float32, same shape."""
    return expit(np.asarray(x, np.float32)).astype(np.float32, copy=False)


def class_keep(meta: ModelMeta, class_mask: NDArray[np.bool_] | None) -> NDArray[np.bool_] | None:
    """(C,) bool of the model classes to report: mapped to a VisDrone id (contract 2 drops the
    unmapped ones) and selected by ``class_mask``; None when every class is kept."""
    keep = np.asarray(meta.category_ids) != DROPPED
    if class_mask is not None:
        keep &= np.asarray(class_mask, bool)
    return None if keep.all() else keep


@lru_cache(maxsize=16)
def level_cells(input_hw: tuple[int, int], strides: tuple[int, ...]) -> tuple[NDArray[np.float32],
                                                                             NDArray[np.float32]]:
    """Cells of a multi-level head over an (H, W) input: per stride s (in order) the
    ceil(H/s) x ceil(W/s) grid, row-major (x fastest).

    Returns (cells_xy (N, 2) float32 integer cell coordinates (x, y), stride (N,) float32 input
    px per cell of each row's level); read-only (cached).
    """
    h, w = input_hw
    cells, per = [], []
    for s in strides:
        gh, gw = -(-h // s), -(-w // s)
        ys, xs = np.divmod(np.arange(gh * gw), gw)
        cells.append(np.stack([xs, ys], 1))
        per.append(np.full(gh * gw, s))
    xy, st = np.concatenate(cells).astype(np.float32), np.concatenate(per).astype(np.float32)
    xy.flags.writeable = st.flags.writeable = False
    return xy, st


def check_rows(name: str, shape: tuple[int, ...], rows: int, cols: int, why: str) -> None:
    """AmotError unless an output's per-image array has shape (rows, cols)."""
    if tuple(shape) != (rows, cols):
        raise AmotError(f"model output {name!r} has shape {list(shape)} per image, expected "
                        f"[{rows}, {cols}] ({why})")


def select_candidates(scores_nc: NDArray[np.floating], keep: NDArray[np.bool_] | None,
                      min_score: float, pre_nms_top_k: int) -> tuple[NDArray[np.intp],
                                                                     NDArray[np.intp],
                                                                     NDArray[np.float32]]:
    """Per prior the best kept class; those with score > min_score, at most ``pre_nms_top_k``
    of them, best first.

    scores_nc: (N, C) class scores in [0, 1] (a view is fine); keep: (C,) bool or None.
    Returns (prior index (K,), class index (K,), score (K,) float32), scores descending.
    """
    if keep is None:
        cls = np.argmax(scores_nc, axis=1)
        best = np.take_along_axis(scores_nc, cls[:, None], axis=1)[:, 0].astype(np.float32)
    else:   # argmax over the kept columns only (first kept index on ties, as before)
        kept = np.flatnonzero(keep)
        if kept.size == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.float32)
        sub = scores_nc[:, kept]
        pos = np.argmax(sub, axis=1)
        best = np.take_along_axis(sub, pos[:, None], axis=1)[:, 0].astype(np.float32)
        cls = kept[pos]
    cand = np.flatnonzero(best > min_score)
    if len(cand) > pre_nms_top_k:
        cand = cand[np.argpartition(-best[cand], pre_nms_top_k - 1)[:pre_nms_top_k]]
    cand = cand[np.argsort(-best[cand], kind="stable")]
    return cand, cls[cand].astype(np.intp), best[cand]


def class_aware_nms(boxes_xyxy: NDArray[np.floating], scores: NDArray[np.float32],
                    class_ids: NDArray[np.integer], iou: float) -> NDArray[np.intp]:
    """Greedy NMS within each class: a box is dropped when its IoU with a kept, higher-scored
    box of the same class exceeds ``iou``. OpenCV's ``cv2.dnn.NMSBoxesBatched`` (boxes as
    x, y, w, h in float64: exact IoU on fractional pixels; stable score sort).

    boxes_xyxy: (K, 4); scores: (K,) > 0; class_ids: (K,). Returns kept rows, scores
    descending. (OpenCV's ``top_k`` argument caps the candidates *before* NMS, so the cap after
    NMS is a slice of the result.) Cost O(K x kept): about 10 ms for 1000 disjoint boxes.
    """
    if len(scores) == 0:
        return np.zeros(0, np.intp)
    b = np.asarray(boxes_xyxy, np.float64)
    xywh = np.concatenate([b[:, :2], b[:, 2:] - b[:, :2]], axis=1)
    kept = cv2.dnn.NMSBoxesBatched(xywh, np.asarray(scores, np.float32),
                                   np.asarray(class_ids, np.int32), 0.0, float(iou))
    return np.asarray(kept, np.intp).reshape(-1)


def appearance_frame(outputs: dict[str, NDArray[np.float32]], meta: ModelMeta,
                     lb: Letterbox) -> ReidFrame | None:
    """The dense map of an ``id`` output [1, D, h, w] at ``meta.appearance_stride``, each cell
    L2-normalised (in place: the output array becomes the map), ``reg`` = 0.5 (cell centres);
    None when the model has no ``id``."""
    if "id" not in outputs:
        return None
    d, h, w = outputs["id"].shape[1:]
    reid = unit_columns(outputs["id"][0].reshape(d, -1), in_place=True)
    stride = meta.appearance_stride
    assert stride is not None, "OnnxDetector refuses an id output without a stride"
    return ReidFrame(reid, np.full((2, h * w), 0.5, np.float32), (h, w), int(stride),
                     lb.ratio, lb.pad_x, lb.pad_y, normalised=True)


def embeddings_at(frame: ReidFrame | None, centers_in_px: NDArray[np.floating]) -> NDArray[np.float32]:
    """(K, 2) input-px points -> (K, D) the map's column at the cell holding each point
    (input px // stride, clipped to the map); (K, 0) without a map."""
    if frame is None:
        return np.zeros((len(centers_in_px), 0), np.float32)
    h, w = frame.map_hw
    cell = np.floor(np.asarray(centers_in_px, np.float64) / frame.stride).astype(np.intp)
    cx, cy = np.clip(cell[:, 0], 0, w - 1), np.clip(cell[:, 1], 0, h - 1)
    return np.ascontiguousarray(frame.reid_map_dhw[:, cy * w + cx].T)


def finish(boxes_in_xyxy: NDArray[np.floating], scores: NDArray[np.float32], cls_idx: NDArray[np.intp],
           outputs: dict[str, NDArray[np.float32]], meta: ModelMeta, lb: Letterbox,
           image_hw: tuple[int, int], top_k: int, nms_iou: float) -> tuple[Detections, ReidFrame | None]:
    """Candidates (K rows, scores descending) -> the frame's detections and appearance map.

    boxes_in_xyxy: (K, 4) input px; scores: (K,); cls_idx: (K,) model class index.
    Class-aware NMS per VisDrone category (two model classes mapped to one category
    suppress each other), ``top_k`` kept, boxes to image px and clipped to ``image_hw`` (H, W),
    boxes thinner than half a pixel dropped. Each embedding is taken at its box centre.
    """
    cats_all = np.asarray(meta.category_ids, np.int32)
    cats = cats_all[cls_idx]
    boxes_in = np.asarray(boxes_in_xyxy, np.float32).reshape(-1, 4)
    keep = class_aware_nms(boxes_in, scores, cats, nms_iou)[:top_k]
    boxes_in, scores, cats = boxes_in[keep], scores[keep], cats[keep]
    boxes = lb.input_to_image(boxes_in.reshape(-1, 2, 2)).reshape(-1, 4)
    ih, iw = image_hw
    np.clip(boxes[:, 0::2], 0, iw, out=boxes[:, 0::2])
    np.clip(boxes[:, 1::2], 0, ih, out=boxes[:, 1::2])
    valid = (boxes[:, 2] - boxes[:, 0] > 0.5) & (boxes[:, 3] - boxes[:, 1] > 0.5)
    frame = appearance_frame(outputs, meta, lb)
    centers = (boxes_in[valid, :2] + boxes_in[valid, 2:]) / 2
    return Detections(boxes[valid].astype(np.float32), scores[valid].astype(np.float32),
                      cats[valid].astype(np.int32), embeddings_at(frame, centers)), frame
