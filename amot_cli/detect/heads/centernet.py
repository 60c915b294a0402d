"""``amot.head = centernet`` (contract 1): JDE head maps -> detections + dense ReID frame.

FairMOT rules: sigmoid (if the model did not) -> 3x3 max-pool NMS -> top-K over classes and
cells -> centre = cell + reg, box = centre -/+ wh/2 (or ltrb) -> x stride -> undo the
letterbox. Each detection's embedding is the L2-normalised ReID map at its centre cell.
Outputs ``hm`` [1, C, h, w], ``wh`` [1, 2|4, h, w], ``reg`` [1, 2, h, w], ``id`` [1, D, h, w]
(``id`` is optional from contract 2 on: without it embeddings are (N, 0) and no frame).
"""
from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.heads.common import class_keep, unit_columns
from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import Letterbox
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError

OUTPUTS = ("hm", "wh", "reg")

_KERNEL = np.ones((3, 3), np.uint8)


def peak_nms(heat_chw: NDArray[np.float32]) -> NDArray[np.float32]:
    """(C, H, W) heatmap -> same, with every cell that is not a 3x3 local maximum set to 0."""
    pooled = np.stack([cv2.dilate(c, _KERNEL) for c in heat_chw])
    return np.where(pooled == heat_chw, heat_chw, 0.0).astype(np.float32, copy=False)


def cell_boxes(cells: NDArray[np.intp], width: int, reg_2n: NDArray[np.float32], size_kn: NDArray[np.float32],
               wh_format: str) -> NDArray[np.float32]:
    """The box each cell regresses: (N,) flat cells of a map ``width`` cells wide, ``reg`` (2, H*W)
    sub-cell centre offsets and ``wh`` (2|4, H*W) sizes -> (N, 4) x1 y1 x2 y2 in feature cells;
    ``wh_format`` ``wh`` (full width, height) or ``ltrb`` (distances from the centre)."""
    ys, xs = np.divmod(cells, width)
    cx, cy = xs + reg_2n[0, cells], ys + reg_2n[1, cells]
    size = size_kn[:, cells]
    if wh_format == "ltrb":
        return np.stack([cx - size[0], cy - size[1], cx + size[2], cy + size[3]], 1)
    return np.stack([cx - size[0] / 2, cy - size[1] / 2, cx + size[0] / 2, cy + size[1] / 2], 1)


def needed_outputs(meta: ModelMeta, graph_outputs: list[str]) -> tuple[str, ...]:
    """The outputs this family reads (``id`` aside); AmotError naming any the graph lacks."""
    missing = [n for n in OUTPUTS + (("id",) if meta.contract < 2 else ()) if n not in graph_outputs]
    if missing:
        raise AmotError(f"model lacks the contract output(s) {', '.join(missing)}")
    return OUTPUTS


def check_channels(meta: ModelMeta, channels: dict[str, int | str | None]) -> None:
    """AmotError when an output's channel count (``channels``: output name -> its dim 1, a str or
    None when the graph leaves it symbolic) contradicts the metadata: ``hm`` has one channel per
    ``amot.classes`` name, ``wh`` 2 or 4 by ``amot.wh_format``, ``reg`` 2, ``id`` ``amot.reid_dim``."""
    expected = {"hm": (len(meta.classes), "amot.classes names"),
                "wh": (4 if meta.wh_format == "ltrb" else 2, f"amot.wh_format={meta.wh_format}"),
                "reg": (2, "a centre offset")}
    if meta.reid_dim:
        expected["id"] = (meta.reid_dim, "amot.reid_dim")
    for name, (want, why) in expected.items():
        got = channels.get(name)
        if isinstance(got, int) and got != want:
            raise AmotError(f"output '{name}' has {got} channels but the metadata says {want} ({why})")


def decode(outputs: dict[str, NDArray[np.float32]], meta: ModelMeta, lb: Letterbox,
           image_hw: tuple[int, int], min_score: float = 0.1, top_k: int = 200,
           class_mask: NDArray[np.bool_] | None = None) -> tuple[Detections, ReidFrame | None]:
    """Model outputs (NCHW, batch 1) -> (detections in image px, ReID frame for AMC).

    image_hw: (H, W) of the original frame (unused: CenterNet boxes are not clipped). class_mask: (C,) bool of hm channels
    to keep (None = all); classes that map to no VisDrone id (contract 2) are never kept.
    """
    hm = outputs["hm"][0]
    if not meta.hm_sigmoid:
        hm = 1.0 / (1.0 + np.exp(-hm))
    keep = class_keep(meta, class_mask)
    if keep is not None:
        hm = hm * keep[:, None, None]
    c, h, w = hm.shape
    peaks = peak_nms(np.ascontiguousarray(hm, dtype=np.float32)).reshape(-1)
    cand = np.flatnonzero(peaks > min_score)
    if len(cand) > top_k:
        cand = cand[np.argpartition(-peaks[cand], top_k - 1)[:top_k]]
    cand = cand[np.argsort(-peaks[cand], kind="stable")]
    scores = peaks[cand]
    channel, cell = np.divmod(cand, h * w)
    reg = outputs["reg"][0].reshape(2, -1).astype(np.float32, copy=False)
    size = outputs["wh"][0].reshape(outputs["wh"].shape[1], -1)
    s = meta.stride
    corners = (cell_boxes(cell, w, reg, size, meta.wh_format) * s).reshape(-1, 2, 2)
    boxes = lb.input_to_image(corners).reshape(-1, 4)
    # not clipped to the image: FairMOT's ctdet_post_process does not clip either (the GFL and
    # YOLO families clip, as their reference post-processing does); degenerate boxes dropped
    valid = (boxes[:, 2] - boxes[:, 0] > 0.5) & (boxes[:, 3] - boxes[:, 1] > 0.5)
    cats = np.asarray(meta.category_ids, np.int32)[channel]
    if "id" not in outputs:
        return Detections(boxes[valid].astype(np.float32), scores[valid].astype(np.float32),
                          cats[valid], np.zeros((int(valid.sum()), 0), np.float32)), None
    reid = unit_columns(outputs["id"][0].reshape(outputs["id"].shape[1], -1), in_place=True)
    dets = Detections(boxes[valid].astype(np.float32), scores[valid].astype(np.float32), cats[valid],
                      np.ascontiguousarray(reid[:, cell[valid]].T))
    frame = ReidFrame(reid, np.ascontiguousarray(reg), (h, w), s, lb.ratio, lb.pad_x, lb.pad_y,
                      normalised=True)
    return dets, frame
