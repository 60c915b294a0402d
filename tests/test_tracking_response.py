"""Dense responses: one matmul + argmax, cells -> image px with reg and letterbox undone."""
from __future__ import annotations

import numpy as np

from amot_cli.detections import ReidFrame
from amot_cli.tracking.response import argmax_cells, response_peaks


def test_peak_cell_to_image_pixels_hand_value():
    # 2 x 3 map, D = 3; cell 4 = (y 1, x 1) holds e_z
    emap = np.zeros((3, 6), np.float32)
    emap[0, :] = 1.0
    emap[:, 4] = [0, 0, 1]
    emap[:, 2] = [0, 1, 0]
    reg = np.zeros((2, 6), np.float32)
    reg[:, 4] = [0.25, 0.5]
    reid = ReidFrame(emap, reg, (2, 3), stride=4, ratio=0.5, pad_x=1.0, pad_y=2.0)
    peaks = response_peaks(np.array([[0, 0, 1], [0, 1, 0]], np.float32), reid)
    assert list(peaks.cells) == [4, 2]
    # cell 4: x = ((1 + .25) * 4 - 1) / .5 = 8, y = ((1 + .5) * 4 - 2) / .5 = 8
    # cell 2 = (y 0, x 2), reg 0: x = (8 - 1) / .5 = 14, y = (0 - 2) / .5 = -4
    np.testing.assert_allclose(peaks.centers_px, [[8, 8], [14, -4]])
    np.testing.assert_allclose(peaks.similarity, [1, 1])


def test_blocked_argmax_equals_full_matmul():
    rng = np.random.default_rng(0)
    emap = rng.standard_normal((16, 1000)).astype(np.float32)
    emap /= np.linalg.norm(emap, axis=0)
    q = rng.standard_normal((9, 16)).astype(np.float32)
    cells, sim = argmax_cells(q, emap, block_cells=37)
    full = q @ emap
    np.testing.assert_array_equal(cells, full.argmax(axis=1))
    np.testing.assert_allclose(sim, full.max(axis=1), rtol=1e-6)
    assert response_peaks(np.zeros((0, 16), np.float32),
                          ReidFrame(emap, np.zeros((2, 1000), np.float32), (10, 100))
                          ).centers_px.shape == (0, 2)


# ----------------------------------------------------------------- pruned path (exactness)
import pytest  # noqa: E402

from amot_cli.tracking import response as resp  # noqa: E402


def _smooth_map(h: int, w: int, d: int = 128, rank: int = 6, objects: int = 20, seed: int = 0
                ) -> np.ndarray:
    """(D, h*w) unit-column map: a smooth low-rank background field + small object blobs."""
    rng = np.random.default_rng(seed)
    fields = rng.standard_normal((rank, h + 16, w + 16))
    for _ in range(2):                                   # box-blur (8 cells) twice per axis
        c = np.cumsum(fields, axis=1)
        fields = (c[:, 8:] - c[:, :-8]) / 8
        c = np.cumsum(fields, axis=2)
        fields = (c[:, :, 8:] - c[:, :, :-8]) / 8
    fields = fields.reshape(rank, -1)
    fields /= fields.std(axis=1, keepdims=True)
    mean = rng.standard_normal(d)
    emap = (mean[:, None] + rng.standard_normal((d, rank)) @ fields
            + 0.05 * rng.standard_normal((d, h * w)))
    emap = emap.reshape(d, h, w)
    for _ in range(objects):
        y, x = rng.integers(0, h - 2), rng.integers(0, w - 2)
        emap[:, y:y + 2, x:x + 2] = (mean + 1.5 * rng.standard_normal(d))[:, None, None]
    emap = emap.reshape(d, -1).astype(np.float32)
    return emap / np.linalg.norm(emap, axis=0)


def _queries_from(emap: np.ndarray, m: int, noise: float, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = emap[:, rng.integers(0, emap.shape[1], m)].T + noise * rng.standard_normal(
        (m, emap.shape[0]))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def _reference(q: np.ndarray, emap: np.ndarray) -> np.ndarray:
    """Argmax of the float64 response, ties (within 1e-12) -> lowest flat index."""
    v = q.astype(np.float64) @ emap.astype(np.float64)
    return (v >= v.max(axis=1, keepdims=True) - 1e-12).argmax(axis=1)


@pytest.fixture(autouse=True)
def _fresh_adaptation(monkeypatch):
    monkeypatch.setattr(resp, "_ADAPT", {"streak": 0, "skip": 0})


@pytest.mark.parametrize("hw", [(40, 60), (37, 53), (152, 272)])
@pytest.mark.parametrize("noise, prunes", [(0.02, True), (0.04, True), (0.2, False)])
def test_pruned_equals_full_argmax_on_smooth_fields(hw, noise, prunes):
    emap = _smooth_map(*hw, seed=hw[0])
    q = _queries_from(emap, 60, noise)
    cells, sim = argmax_cells(q, emap, method="pruned")
    full = q @ emap
    np.testing.assert_array_equal(cells, _reference(q, emap))
    top2 = np.sort(full, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 1e-5          # no float32 near-tie: plain np.argmax
    np.testing.assert_array_equal(cells[clear], full.argmax(axis=1)[clear])
    np.testing.assert_allclose(sim, full.max(axis=1), rtol=0, atol=1e-6)
    s = resp.cached_summary(emap)
    assert s is not None
    if prunes:          # queries near the map's subspace: the bound prunes almost every cell
        assert s.stats["fallbacks"] == 0 and s.stats["candidates"] < 0.15 * emap.shape[1]
    np.testing.assert_array_equal(argmax_cells(q, emap)[0], cells)          # auto
    np.testing.assert_array_equal(argmax_cells(q, emap, method="dense")[0], cells)


def test_pruned_ties_resolve_to_lowest_flat_index():
    emap = _smooth_map(30, 50, seed=3)
    target = emap[:, 777].copy()
    for k in (1400, 90, 1234, 1499):               # exact duplicates, before and after 777
        emap[:, k] = target
    q = np.stack([target, target * 3.0, emap[:, 5]])   # non-unit query too
    cells, _ = argmax_cells(q, emap, method="pruned")
    np.testing.assert_array_equal(cells, _reference(q, emap))
    assert cells[0] == cells[1] == 90
    np.testing.assert_array_equal(argmax_cells(q, emap, method="dense")[0], cells)
    # dense path: duplicates split over blocks of 37 cells, BLAS rounding differs per block
    np.testing.assert_array_equal(argmax_cells(q, emap, block_cells=37, method="dense")[0],
                                  cells)


def test_pruned_edge_cases():
    emap = _smooth_map(20, 31, seed=4)
    empty_cells, empty_sim = argmax_cells(np.zeros((0, 128), np.float32), emap, method="pruned")
    assert empty_cells.shape == (0,) and empty_sim.shape == (0,)
    one = _queries_from(emap, 1, 0.1)
    assert argmax_cells(one, emap, method="pruned")[0][0] == (one @ emap).argmax()
    # all-equal map: the bound cannot prune -> dense fallback; exact ties -> cell 0 (float32
    # BLAS alone may round identical columns differently by an ulp depending on position)
    flat = np.repeat(emap[:, :1], emap.shape[1], axis=1)
    q = _queries_from(emap, 9, 0.3)
    cells, _ = argmax_cells(q, flat, method="pruned")
    np.testing.assert_array_equal(cells, np.zeros(9, np.intp))
    assert resp.cached_summary(flat).stats["fallbacks"] == 1
    # zero columns (norm 0 <= 1) and a tiny D (basis spans everything)
    holes = emap.copy()
    holes[:, ::7] = 0.0
    np.testing.assert_array_equal(argmax_cells(q, holes, method="pruned")[0], _reference(q, holes))
    small = _smooth_map(9, 11, d=3, rank=2, objects=2, seed=5)
    qs = _queries_from(small, 12, 0.5)
    np.testing.assert_array_equal(argmax_cells(qs, small, method="pruned")[0],
                                  _reference(qs, small))


def test_map_with_long_columns_is_not_pruned():
    emap = 2.0 * _smooth_map(30, 40, seed=8)          # breaks the norm <= 1 contract
    q = _queries_from(emap / 2.0, 30, 0.02)
    np.testing.assert_array_equal(argmax_cells(q, emap, method="pruned")[0], _reference(q, emap))
    assert resp.cached_summary(emap).prunes is False


def test_random_maps_fall_back_and_auto_stops_summarising():
    rng = np.random.default_rng(7)
    q = rng.standard_normal((20, 128)).astype(np.float32)
    for k in range(resp.FAIL_STREAK + 2):
        emap = rng.standard_normal((128, 3000)).astype(np.float32)
        emap /= np.linalg.norm(emap, axis=0)
        np.testing.assert_array_equal(argmax_cells(q, emap)[0], _reference(q, emap))
        assert (resp.cached_summary(emap) is None) == (k >= resp.FAIL_STREAK)


def test_summary_is_cached_per_map_array_and_released():
    emap = _smooth_map(16, 24, seed=6)
    s = resp.summarize(emap)
    assert resp.summarize(emap) is s and resp.cached_summary(emap.copy()) is None
    key = id(emap)
    del emap
    assert key not in resp._SUMMARIES
