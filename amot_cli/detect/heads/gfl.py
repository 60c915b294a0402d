"""``amot.head = gfl``: NanoDet / GFL heads (per-level class scores + distribution regression).

Keys (:class:`amot_cli.detect.head_params.GflParams`): ``amot.gfl.strides``, ``reg_max`` (R),
``layout`` (``split``: ``cls`` [1, N, C] + ``reg`` [1, N, 4(R+1)]; ``packed``: one output
[1, N, C + 4(R+1)], scores first, as NanoDet-Plus's ONNX export writes), ``output``,
``score_sigmoid``, ``center_offset``, ``nms_iou``. N = sum over the strides of
ceil(H/s) * ceil(W/s) priors, row-major per level.

Decode: best kept class per prior, score > min_score, top-k -> softmax over each side's R+1
bins, expectation x stride = distances l, t, r, b (input px) from the prior centre
((x + offset) s, (y + offset) s) -> box (cx - l, cy - t, cx + r, cy + b) -> class-aware NMS
-> top-k -> image px (:func:`amot_cli.detect.heads.common.finish`).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.head_params import GflParams
from amot_cli.detect.heads.common import (PRE_NMS_TOP_K, check_rows, class_keep, finish, level_cells,
                                          select_candidates, sigmoid)
from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import Letterbox
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError


def _params(meta: ModelMeta) -> GflParams:
    assert isinstance(meta.head_params, GflParams)
    return meta.head_params


def needed_outputs(meta: ModelMeta, graph_outputs: list[str]) -> tuple[str, ...]:
    """``cls`` + ``reg`` (split) or ``amot.gfl.output`` (packed); AmotError if one is missing."""
    p = _params(meta)
    names = ("cls", "reg") if p.layout == "split" else (p.output,)
    missing = [n for n in names if n not in graph_outputs]
    if missing:
        raise AmotError(f"model lacks the output(s) {', '.join(missing)} of amot.head=gfl "
                        f"(amot.gfl.layout={p.layout}; the graph has {', '.join(graph_outputs)})")
    return names


def distances_px(logits_k4b: NDArray[np.floating], stride: NDArray[np.floating]) -> NDArray[np.float32]:
    """(K, 4, R+1) distribution logits -> (K, 4) distances l, t, r, b in input px:
    softmax over the bins, expectation over bin indices 0..R, times each row's stride (K,)."""
    z = np.asarray(logits_k4b, np.float32)
    z = np.exp(z - z.max(axis=2, keepdims=True))
    z /= z.sum(axis=2, keepdims=True)
    expect = z @ np.arange(z.shape[2], dtype=np.float32)
    return (expect * np.asarray(stride, np.float32)[:, None]).astype(np.float32)


def decode(outputs: dict[str, NDArray[np.float32]], meta: ModelMeta, lb: Letterbox,
           image_hw: tuple[int, int], min_score: float = 0.1, top_k: int = 200,
           class_mask: NDArray[np.bool_] | None = None,
           pre_nms_top_k: int = PRE_NMS_TOP_K) -> tuple[Detections, ReidFrame | None]:
    """GFL outputs (batch 1) -> (detections in image px, appearance frame or None).

    meta.input_hw must be the (H, W) the network ran at; image_hw: (H, W) of the frame, for
    clipping; class_mask: (C,) bool of model classes to keep (None = all mapped ones).
    """
    p = _params(meta)
    c, bins = len(meta.classes), p.reg_max + 1
    cells_xy, stride = level_cells(meta.input_hw, p.strides)
    n = len(stride)
    why = (f"{n} priors = strides {list(p.strides)} over {meta.input_hw[0]}x{meta.input_hw[1]}, "
           f"{c} classes, reg_max {p.reg_max}")
    if p.layout == "split":
        scores, dist = outputs["cls"][0], outputs["reg"][0]
        check_rows("cls", scores.shape, n, c, why)
        check_rows("reg", dist.shape, n, 4 * bins, why)
    else:
        packed = outputs[p.output][0]
        check_rows(p.output, packed.shape, n, c + 4 * bins, why)
        scores, dist = packed[:, :c], packed[:, c:]
    if not p.score_sigmoid:
        scores = sigmoid(scores)
    idx, cls, score = select_candidates(scores, class_keep(meta, class_mask), min_score, pre_nms_top_k)
    d = distances_px(dist[idx].reshape(-1, 4, bins), stride[idx])
    centers = (cells_xy[idx] + np.float32(p.center_offset)) * stride[idx, None]
    boxes = np.concatenate([centers - d[:, :2], centers + d[:, 2:]], axis=1)
    return finish(boxes, score, cls, outputs, meta, lb, image_hw, top_k, p.nms_iou)
