"""``amot.head = yolo``: ultralytics v8+/YOLO11 and YOLOX exports (one box + score output).

Keys (:class:`amot_cli.detect.head_params.YoloParams`): ``amot.yolo.output`` (default: the
model's first output), ``layout`` (``channels_first`` [1, K, N] | ``channels_last`` [1, N, K];
absent: the axis of length K), ``box`` (``cxcywh`` | ``xyxy``, input px), ``objectness``
(column 4 is objectness, score = obj * cls: YOLOX / v5), ``grid_strides`` (a raw YOLOX head:
xy = (raw + cell) s, wh = exp(raw) s per level, levels concatenated row-major),
``nms_iou``. K = 4 (+1 with objectness) + C. Scores are used as given (those exports already
apply the sigmoid).

Decode: best kept class per row, score > min_score, top-k -> boxes (input px) -> class-aware
NMS -> top-k -> image px (:func:`amot_cli.detect.heads.common.finish`).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.head_params import YoloParams
from amot_cli.detect.heads.common import (PRE_NMS_TOP_K, class_keep, finish, level_cells,
                                          select_candidates)
from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import Letterbox
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError


def _params(meta: ModelMeta) -> YoloParams:
    assert isinstance(meta.head_params, YoloParams)
    return meta.head_params


def needed_outputs(meta: ModelMeta, graph_outputs: list[str]) -> tuple[str, ...]:
    """``amot.yolo.output``, else the graph's first output other than ``id``."""
    p = _params(meta)
    if p.output is not None:
        if p.output not in graph_outputs:
            raise AmotError(f"model lacks the output {p.output!r} named by amot.yolo.output "
                            f"(the graph has {', '.join(graph_outputs)})")
        return (p.output,)
    others = [n for n in graph_outputs if n != "id"]
    if not others:
        raise AmotError("amot.head=yolo needs a box output besides 'id'")
    return (others[0],)


def rows_nk(out: NDArray[np.float32], k: int, layout: str | None, name: str) -> NDArray[np.float32]:
    """The output [1, K, N] or [1, N, K] -> an (N, K) view; ``layout`` None infers it from the
    axis of length K. AmotError on any other shape."""
    shape = list(out.shape)
    if len(shape) != 3 or shape[0] != 1:
        raise AmotError(f"model output {name!r} has shape {shape}, expected [1, {k}, N] or [1, N, {k}]")
    if layout is None:
        first, last = shape[1] == k, shape[2] == k
        if first and last:
            raise AmotError(f"model output {name!r} is {shape}: set amot.yolo.layout "
                            "(both axes have the column count)")
        layout = "channels_first" if first else "channels_last" if last else None
    rows = out[0].T if layout == "channels_first" else out[0] if layout == "channels_last" else None
    if rows is None or rows.shape[1] != k:
        raise AmotError(f"model output {name!r} has shape {shape}: expected {k} columns (4 box, "
                        f"objectness if amot.yolo.objectness, one per class) on the "
                        f"{layout or 'second or third'} axis")
    return rows


def decode(outputs: dict[str, NDArray[np.float32]], meta: ModelMeta, lb: Letterbox,
           image_hw: tuple[int, int], min_score: float = 0.1, top_k: int = 200,
           class_mask: NDArray[np.bool_] | None = None,
           pre_nms_top_k: int = PRE_NMS_TOP_K) -> tuple[Detections, ReidFrame | None]:
    """YOLO output (batch 1) -> (detections in image px, appearance frame or None).

    meta.input_hw must be the (H, W) the network ran at; image_hw: (H, W) of the frame, for
    clipping; class_mask: (C,) bool of model classes to keep (None = all mapped ones).
    """
    p = _params(meta)
    name = p.output or next(n for n in outputs if n != "id")
    first = 5 if p.objectness else 4
    rows = rows_nk(outputs[name], first + len(meta.classes), p.layout, name)
    scores = rows[:, first:]
    if p.objectness:
        scores = scores * rows[:, 4:5]
    idx, cls, score = select_candidates(scores, class_keep(meta, class_mask), min_score, pre_nms_top_k)
    raw = rows[idx, :4].astype(np.float32)
    if p.grid_strides is not None:
        cells_xy, stride = level_cells(meta.input_hw, p.grid_strides)
        if len(stride) != rows.shape[0]:
            raise AmotError(f"model output {name!r} has {rows.shape[0]} rows, but amot.yolo.grid_strides "
                            f"{list(p.grid_strides)} over {meta.input_hw[0]}x{meta.input_hw[1]} "
                            f"give {len(stride)}")
        s = stride[idx, None]
        raw = np.concatenate([(raw[:, :2] + cells_xy[idx]) * s, np.exp(raw[:, 2:]) * s], axis=1)
    if p.box == "cxcywh":
        half = raw[:, 2:] / 2
        boxes = np.concatenate([raw[:, :2] - half, raw[:, :2] + half], axis=1)
    else:
        boxes = raw
    return finish(boxes, score, cls, outputs, meta, lb, image_hw, top_k, p.nms_iou)
