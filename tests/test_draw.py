"""Label placement: readable labels in dense scenes."""
from __future__ import annotations

import numpy as np

from amot_cli.io.draw import Annotator, place_labels


def _overlaps(rects: np.ndarray) -> int:
    """Number of overlapping pairs among (M, 4) x, y, w, h rectangles (pixel-exact)."""
    x1, y1 = rects[:, 0], rects[:, 1]
    x2, y2 = x1 + rects[:, 2], y1 + rects[:, 3]
    ox = np.minimum(x2[:, None], x2[None]) - np.maximum(x1[:, None], x1[None])
    oy = np.minimum(y2[:, None], y2[None]) - np.maximum(y1[:, None], y1[None])
    hit = (ox > 0) & (oy > 0)
    return int(np.triu(hit, 1).sum())


def test_dense_labels_do_not_hide_each_other() -> None:
    # 8 x 6 tightly packed 24 x 20 px boxes (a parking lot), labels 40 x 12 px: the naive
    # "above the box" spot of each label covers its neighbours' labels
    ys, xs = np.mgrid[0:6, 0:8]
    boxes = np.stack([100 + xs * 26, 80 + ys * 22, 124 + xs * 26, 100 + ys * 22], -1).reshape(-1, 4)
    sizes = np.tile([40, 12], (len(boxes), 1))
    naive = np.c_[boxes[:, 0], boxes[:, 1] - 12, sizes]
    assert _overlaps(naive) > 20
    corners = place_labels(boxes, sizes, (640, 480))
    rects = np.c_[corners, sizes]
    assert _overlaps(rects) == 0
    assert (corners >= 0).all() and (corners[:, 0] + 40 <= 640).all() and (corners[:, 1] + 12 <= 480).all()
    # each label stays near its own box (within a few label heights)
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    assert (np.abs(corners + sizes / 2 - centre).max(axis=1) < 90).all()


def test_sparse_labels_sit_above_their_boxes_and_clip_to_the_image() -> None:
    boxes = np.array([[50, 60, 90, 100], [300, 200, 340, 260], [0, 0, 20, 20]])
    sizes = np.array([[30, 12], [30, 12], [30, 12]])
    corners = place_labels(boxes, sizes, (400, 300))
    assert corners[0].tolist() == [50, 48] and corners[1].tolist() == [300, 188]
    assert corners[2].tolist() == [0, 20]            # no room above the top edge: below the box


def test_annotator_draws_every_label() -> None:
    img = np.zeros((240, 320, 3), np.uint8)
    ids = np.arange(1, 13)
    ys, xs = np.mgrid[0:3, 0:4]
    boxes = np.stack([60 + xs * 22, 60 + ys * 20, 80 + xs * 22, 78 + ys * 20], -1).reshape(-1, 4)
    Annotator().draw(img, ids, boxes.astype(np.float32), np.full(12, 4, np.int32), 1)
    assert img.any() and img.shape == (240, 320, 3)
