"""Shared decoder steps: class-aware NMS against a plain greedy reference, level grids,
candidate selection and the id-map lookup."""
from __future__ import annotations

import numpy as np

from amot_cli.detect.heads.common import (class_aware_nms, embeddings_at, level_cells,
                                          select_candidates)
from amot_cli.detections import ReidFrame


def _greedy_nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, thr: float) -> list[int]:
    """Textbook greedy NMS, one box at a time in descending-score order (stable)."""
    kept: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        ok = True
        for j in kept:
            if classes[j] != classes[i]:
                continue
            iw = min(boxes[i, 2], boxes[j, 2]) - max(boxes[i, 0], boxes[j, 0])
            ih = min(boxes[i, 3], boxes[j, 3]) - max(boxes[i, 1], boxes[j, 1])
            inter = max(iw, 0.0) * max(ih, 0.0)
            union = ((boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
                     + (boxes[j, 2] - boxes[j, 0]) * (boxes[j, 3] - boxes[j, 1]) - inter)
            if inter / union > thr:
                ok = False
                break
        if ok:
            kept.append(int(i))
    return kept


def test_class_aware_nms_matches_greedy_reference() -> None:
    rng = np.random.default_rng(5)
    for _ in range(60):
        n = int(rng.integers(1, 120))
        xy = rng.random((n, 2)) * 150
        boxes = np.c_[xy, xy + rng.random((n, 2)) * 50 + 2].astype(np.float32)
        scores = np.round(rng.random(n) * 0.9 + 0.05, 2).astype(np.float32)   # ties included
        order = np.argsort(-scores, kind="stable")          # the decoders pass candidates sorted
        boxes, scores = boxes[order], scores[order]
        classes = rng.integers(1, 4, n)
        thr = float(rng.choice([0.3, 0.5, 0.65]))
        got = class_aware_nms(boxes, scores, classes, thr).tolist()
        assert got == _greedy_nms(boxes.astype(np.float64), scores, classes, thr)
    assert class_aware_nms(np.zeros((0, 4)), np.zeros(0, np.float32), np.zeros(0, int), 0.5).shape == (0,)


def test_level_cells_ceil_and_row_major() -> None:
    cells, stride = level_cells((40, 72), (16, 32))      # ceil: 3x5 then 2x3
    assert len(cells) == 15 + 6 and stride.tolist() == [16] * 15 + [32] * 6
    assert cells[:6].tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [0, 1]]
    assert cells[15:].tolist() == [[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1]]


def test_select_candidates_best_kept_class_threshold_and_cap() -> None:
    scores = np.array([[0.2, 0.9], [0.5, 0.1], [0.05, 0.08], [0.3, 0.6], [0.7, 0.2]], np.float32)
    idx, cls, best = select_candidates(scores, None, 0.1, 10)
    assert idx.tolist() == [0, 4, 3, 1] and cls.tolist() == [1, 0, 1, 0]
    np.testing.assert_allclose(best, [0.9, 0.7, 0.6, 0.5])
    idx, cls, best = select_candidates(scores, np.array([True, False]), 0.1, 2)   # class 1 not kept
    assert idx.tolist() == [4, 1] and cls.tolist() == [0, 0]


def test_embeddings_at_clips_to_the_map() -> None:
    reid = np.arange(2 * 6, dtype=np.float32).reshape(2, 6)   # map 2x3, stride 4
    frame = ReidFrame(reid, np.full((2, 6), 0.5, np.float32), (2, 3), 4, normalised=True)  # raw values
    pts = np.array([[5.0, 1.0], [100.0, 100.0], [-3.0, 7.9]])   # cells (1,0), clipped (2,1), (0,1)
    np.testing.assert_array_equal(embeddings_at(frame, pts), reid[:, [1, 5, 3]].T)
    assert embeddings_at(None, pts).shape == (3, 0)


def test_select_candidates_with_a_class_mask_equals_masking_the_scores() -> None:
    """The kept-columns argmax gives what the textbook "unkept classes score -1" form gives,
    ties (first kept class wins) included."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        n, c = int(rng.integers(1, 300)), int(rng.integers(1, 12))
        scores = np.round(rng.random((n, c)), 1).astype(np.float32)       # many ties
        keep = rng.random(c) < 0.6
        masked = np.where(keep[None, :], scores, -1.0)
        ref_cls = masked.argmax(axis=1)
        ref_best = masked[np.arange(n), ref_cls]
        ref_idx = np.flatnonzero(ref_best > 0.25)
        ref_idx = ref_idx[np.argsort(-ref_best[ref_idx], kind="stable")]
        idx, cls, best = select_candidates(scores, keep, 0.25, 10_000)
        assert idx.tolist() == ref_idx.tolist()
        assert cls.tolist() == ref_cls[ref_idx].tolist()
        np.testing.assert_array_equal(best, ref_best[ref_idx])


def test_unit_columns_in_place_only_on_an_owned_float32_array() -> None:
    from amot_cli.detect.heads.common import normalise_columns, unit_columns
    rng = np.random.default_rng(2)
    x = rng.standard_normal((7, 30)).astype(np.float32)
    x[:, 3] = 0.0                                                        # zero column stays zero
    ref = normalise_columns(x.copy())
    y = x.copy()
    out = unit_columns(y, in_place=True)
    assert out is y
    np.testing.assert_array_equal(out, ref)
    z = x.copy()
    out = unit_columns(z)                                                # default: a new array
    assert out is not z and np.array_equal(z, x) and np.array_equal(out, ref)
    x64 = x.astype(np.float64)
    out = unit_columns(x64, in_place=True)                               # not float32: a copy
    assert out.dtype == np.float32 and np.array_equal(x64, x.astype(np.float64))
