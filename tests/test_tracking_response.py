"""Dense responses: one matmul + argmax, cells -> image px with reg and letterbox undone."""
from __future__ import annotations

import numpy as np

from amot_cli.detections import ReidFrame
from amot_cli.tracking.response import argmax_cells, response_peaks


def test_peak_cell_to_image_pixels_hand_value():
    # 2 x 3 map, D = 3; cell 4 = (y 1, x 1) holds e_z, cell 2 holds e_y, the others e_x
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


def _hinted(q: np.ndarray, emap: np.ndarray, hw: tuple[int, int], seed: int = 2) -> dict:
    """Pruned-path keyword arguments with a summary and hints (the true peak for some queries,
    random cells for the others: hints change the speed only)."""
    rng = np.random.default_rng(seed)
    hints = _reference(q, emap)
    wrong = rng.random(len(q)) < 0.5
    hints[wrong] = rng.integers(0, emap.shape[1], int(wrong.sum()))
    return {"summary": resp.summarize(emap, hw), "hint_cells": hints}


@pytest.mark.parametrize("hw", [(40, 60), (37, 53), (152, 272)])
@pytest.mark.parametrize("noise, prunes", [(0.02, True), (0.04, True), (0.2, False)])
def test_pruned_equals_full_argmax_on_smooth_fields(hw, noise, prunes):
    emap = _smooth_map(*hw, seed=hw[0])
    q = _queries_from(emap, 60, noise)
    full = q @ emap
    top2 = np.sort(full, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 1e-5          # no float32 near-tie: plain np.argmax
    kwargs = [{"map_hw": hw}, _hinted(q, emap, hw)]
    for kw in kwargs:
        cells, sim = argmax_cells(q, emap, method="pruned", **kw)
        np.testing.assert_array_equal(cells, _reference(q, emap))
        np.testing.assert_array_equal(cells[clear], full.argmax(axis=1)[clear])
        np.testing.assert_allclose(sim, full.max(axis=1), rtol=0, atol=1e-6)
    s = kwargs[1]["summary"]
    if prunes:          # queries near the map's subspace: the bound prunes almost every cell
        assert s.stats["fallbacks"] == 0 and s.stats["candidates"] < 0.15 * emap.shape[1] * len(q)
    np.testing.assert_array_equal(argmax_cells(q, emap, map_hw=hw)[0], cells)          # auto
    np.testing.assert_array_equal(argmax_cells(q, emap, method="dense")[0], cells)


def test_pruned_ties_resolve_to_lowest_flat_index():
    emap = _smooth_map(30, 50, seed=3)
    target = emap[:, 777].copy()
    for k in (1400, 90, 1234, 1499):               # exact duplicates, before and after 777
        emap[:, k] = target
    q = np.stack([target, target * 3.0, emap[:, 5]])   # non-unit query too
    for kw in ({"map_hw": (30, 50)}, {"summary": resp.summarize(emap, (30, 50)),
                                      "hint_cells": np.array([1499, 1234, 5])}):
        cells, _ = argmax_cells(q, emap, method="pruned", **kw)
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
    assert argmax_cells(one, emap, method="pruned", map_hw=(20, 31))[0][0] == (one @ emap).argmax()
    # all-equal map: the bound cannot prune -> dense fallback; exact ties -> cell 0 (float32
    # BLAS alone may round identical columns differently by an ulp depending on position)
    flat = np.repeat(emap[:, :1], emap.shape[1], axis=1)
    q = _queries_from(emap, 9, 0.3)
    s = resp.summarize(flat, (20, 31))
    cells, _ = argmax_cells(q, flat, method="pruned", summary=s)
    np.testing.assert_array_equal(cells, np.zeros(9, np.intp))
    assert s.stats["fallbacks"] == 1 and s.prunes is False
    # zero columns (norm 0 <= 1), map sizes not a multiple of the block, a tiny D (the basis
    # spans everything)
    holes = emap.copy()
    holes[:, ::7] = 0.0
    np.testing.assert_array_equal(argmax_cells(q, holes, method="pruned", map_hw=(20, 31))[0],
                                  _reference(q, holes))
    small = _smooth_map(9, 11, d=3, rank=2, objects=2, seed=5)
    qs = _queries_from(small, 12, 0.5)
    np.testing.assert_array_equal(argmax_cells(qs, small, method="pruned", map_hw=(9, 11))[0],
                                  _reference(qs, small))
    with pytest.raises(ValueError, match="queries"):
        argmax_cells(np.zeros((3, 5), np.float32), emap)


def test_map_with_long_columns_is_not_pruned():
    emap = 2.0 * _smooth_map(30, 40, seed=8)          # breaks the norm <= 1 contract
    q = _queries_from(emap / 2.0, 30, 0.02)
    s = resp.summarize(emap, (30, 40))
    np.testing.assert_array_equal(argmax_cells(q, emap, method="pruned", summary=s)[0],
                                  _reference(q, emap))
    assert s.prunes is False


def test_cells_of_blocks_cover_the_map_once():
    for hw in [(8, 12), (9, 11), (1, 5)]:
        nb = -(-hw[0] // resp.BLOCK) * -(-hw[1] // resp.BLOCK)
        cells = resp.cells_of_blocks(np.arange(nb), hw)
        np.testing.assert_array_equal(cells, np.arange(hw[0] * hw[1]))
    # block 1 of a 9 x 11 map (3 blocks per row): rows 0-3, columns 4-7
    np.testing.assert_array_equal(resp.cells_of_blocks(np.array([1]), (9, 11)),
                                  [r * 11 + c for r in range(4) for c in range(4, 8)])


def test_block_bounds_hold_for_every_cell():
    emap = _smooth_map(37, 53, seed=9)
    s = resp.summarize(emap, (37, 53))
    q = _queries_from(emap, 40, 0.3, seed=4)
    p = s.basis_dp.shape[1]
    b = q @ s.basis_dp
    u = np.sqrt(np.maximum((q * q).sum(1) - (b * b).sum(1), 0) + resp.NORM_TOL * (q * q).sum(1))
    ub = np.concatenate([b, np.abs(b), u[:, None]], 1) @ s.block_rows
    exact = q @ emap
    nb = s.block_rows.shape[1]
    for blk in range(nb):
        cells = resp.cells_of_blocks(np.array([blk]), (37, 53))
        assert (exact[:, cells].max(axis=1) <= ub[:, blk] + 1e-5).all()
        cell_ub = np.concatenate([b, u[:, None]], 1) @ s.cell_rows[:, cells]
        assert (exact[:, cells] <= cell_ub + 1e-5).all()
    assert s.cell_rows.shape == (p + 1, 37 * 53)


def test_random_maps_fall_back_and_the_engine_stops_summarising():
    rng = np.random.default_rng(7)
    q = rng.standard_normal((20, 128)).astype(np.float32)
    engine = resp.ResponseEngine()
    summarised = []
    for k in range(resp.FAIL_STREAK + 6):
        emap = rng.standard_normal((128, 3000)).astype(np.float32)
        frame = ReidFrame(emap, np.zeros((2, 3000), np.float32), (30, 100))
        peaks = engine.peaks(q, frame)
        np.testing.assert_array_equal(peaks.cells, _reference(q, frame.reid_map_dhw))
        summarised.append(resp.SUMMARY_KEY in frame.derived)
    # the first map is tried; then the failure streak (or the path timings) stop the summaries.
    # Whatever the timings say, every summarised map fails and a dense map does not reset the
    # streak, so at most FAIL_STREAK maps are summarised before SKIP_MAPS (> the maps left) are
    # skipped; where the timed choice interleaves dense maps they may come later than map
    # FAIL_STREAK (a loaded machine made one dense map look dear and failed a positional bound)
    assert resp.SKIP_MAPS > len(summarised)  # the premise: a skip lasts past this test's maps
    assert summarised[0] and sum(summarised) <= resp.FAIL_STREAK
    # a fresh engine (another tracker) starts summarising again: no state is shared
    frame = ReidFrame(rng.standard_normal((128, 3000)).astype(np.float32),
                      np.zeros((2, 3000), np.float32), (30, 100))
    resp.ResponseEngine().peaks(q, frame)
    assert resp.SUMMARY_KEY in frame.derived


def test_auto_takes_the_cheaper_path_and_retimes_the_other():
    engine = resp.ResponseEngine()
    assert engine._timed_choice() == "pruned"            # untimed paths first
    engine._record("pruned", 2.0)
    assert engine._timed_choice() == "dense"
    engine._record("dense", 1.0)
    engine.new_maps = 0
    picks = [engine._timed_choice() for _ in range(2 * resp.RETIME_MAPS)]
    assert [i + 1 for i, p in enumerate(picks) if p == "pruned"] == [resp.RETIME_MAPS, 2 * resp.RETIME_MAPS]
    engine._record("dense", 6.0)                         # running mean: 0.8 * 1 + 0.2 * 6 = 2.0
    assert engine.cost_s["dense"] == pytest.approx(2.0)


def test_no_state_keyed_on_array_identity():
    """An array reused in place for the next frame must give that frame's peaks (the old
    module-level cache keyed on id(array) returned the previous map's)."""
    buf = _smooth_map(40, 60, seed=11)
    q = _queries_from(buf, 50, 0.02, seed=3)
    reg = np.zeros((2, 2400), np.float32)
    first = response_peaks(q, ReidFrame(buf, reg, (40, 60)))
    np.testing.assert_array_equal(first.cells, _reference(q, buf))
    new = _smooth_map(40, 60, seed=12)
    buf[:] = new                                     # same array object, new content
    for _ in range(2):
        got = response_peaks(q, ReidFrame(buf, reg, (40, 60)))
        np.testing.assert_array_equal(got.cells, _reference(q, new))
    assert not [k for k, v in vars(resp).items()                 # no module-level state
                if isinstance(v, (dict, list, set)) and not k.startswith("__")]
