"""Dense appearance responses: where in a ReID map is each query embedding most similar?

For M queries (M, D) and a map E (D, H*W) whose columns have L2 norm <= 1 (the
``ReidFrame`` contract: normalised, or zero), the cosine response is the (M x D) @ (D x HW)
product; its argmax along the cells gives each query's peak cell, mapped to image pixels
(sub-cell ``reg`` offset and letterbox undone) by ``ReidFrame.cells_to_image``. float32
throughout (float16 has no BLAS path in NumPy).

Two exact paths, same result: the argmax cell of the full product, ties -> the lowest flat
index. float32 BLAS may round one column differently by an ulp depending on where it falls in
a block (so even a blocked and a one-shot product can disagree on exact ties); both paths
therefore re-score every cell within ``TIE_TOL`` of the float32 maximum in float64 with one
fixed summation order, so duplicated columns tie exactly and the lowest index wins.

* **dense** -- the full product over column blocks so the (M, block) similarity tile stays in
  cache (about ``TILE_FLOATS`` floats, at least ``MIN_BLOCK_CELLS`` cells).
* **pruned** (branch and bound, two levels) -- ReID maps are nearly low rank (one frame's
  cells are mostly background). Per map, once (:func:`summarize`; :func:`frame_summary` keeps
  it on the ``ReidFrame``, so the forward direction at t and the backward one at t+1 share
  it): an orthonormal basis B (D, p) of the map's dominant subspace, each cell's coordinates
  a_k = B^T x_k and a bound e_k >= ||x_k - B a_k||; and per ``BLOCK`` x ``BLOCK`` block of cells the box [lo, hi] of its a_k and the largest e_k. For a query q
  with b = B^T q and u >= ||q - B b||, Cauchy-Schwarz on the residuals gives
  q.x_k <= b.a_k + u e_k <= b.mid + |b|.half + u e_max over a block. A lower bound L on the
  maximum comes from the exact response at a few seed cells (the caller's hint -- where the
  peak is expected, e.g. a track's predicted centre -- and the block with the highest bound);
  only blocks whose bound reaches L - margin, then only their cells whose bound does, can hold
  the argmax, and those (few) cells are evaluated exactly with the same BLAS product as the
  dense path. A query whose bound keeps more than ``FALLBACK_FRACTION`` of the blocks goes
  dense; a map on which every query did is marked so later queries skip the bound.

No module-level state: a summary belongs to its map (``ReidFrame.derived``), the adaptive
"stop summarising maps the bound cannot prune" counters belong to a :class:`ResponseEngine`
(one per tracker). Hints and adaptation only change the speed, never a result.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import ReidFrame

TILE_FLOATS = 1 << 19
MIN_BLOCK_CELLS = 2048
RANK = 8                   # p, dimension of the per-map subspace of the bound
BLOCK = 4                  # the coarse bound works on BLOCK x BLOCK blocks of cells
FALLBACK_FRACTION = 0.25   # a query whose candidate blocks exceed this share -> dense
MIN_QUERIES_TO_SUMMARIZE = 8    # fewer queries on an unsummarised map -> dense
NORM_TOL = 1e-5            # slack on ||x_k|| <= 1 and on float32 orthonormality of B
MARGIN = 1e-4              # relative slack of the bound test (float32 rounding)
TIE_TOL = 2e-5             # relative: float32 values this close are re-scored (float64)
_BASIS_RUNS, _BASIS_RUN = 8, 96   # the basis is estimated from 8 runs of 96 cells
SUMMARY_KEY = "response_summary"  # where frame_summary keeps a frame's summary
# speed-only adaptation of ResponseEngine: after FAIL_STREAK maps in a row on which the bound
# pruned too little, "auto" skips summarising the next SKIP_MAPS maps, then tries again
FAIL_STREAK, SKIP_MAPS = 3, 30
BASIS_REFRESH = 10         # ResponseEngine re-estimates the basis every this many maps
METHODS = ("auto", "dense", "pruned")


@dataclass
class Peaks:
    """Response peaks of M queries.

    centers_px: (M, 2) float32 image-pixel (x, y) of each query's argmax cell (reg included).
    cells: (M,) intp flat cell index (y * map_w + x).
    similarity: (M,) float32 cosine similarity at the peak.
    """

    centers_px: NDArray[np.float32]
    cells: NDArray[np.intp]
    similarity: NDArray[np.float32]

    @classmethod
    def empty(cls) -> "Peaks":
        return cls(np.zeros((0, 2), np.float32), np.zeros(0, np.intp), np.zeros(0, np.float32))

    def take(self, index: NDArray[np.intp] | list[int]) -> "Peaks":
        idx = np.asarray(index, dtype=np.intp)
        return Peaks(self.centers_px[idx], self.cells[idx], self.similarity[idx])


@dataclass
class MapSummary:
    """Per-map data of the pruned path (one (D, HW) map of (H, W) cells; p = min(RANK, D);
    nb = ceil(H / BLOCK) * ceil(W / BLOCK) blocks).

    basis_dp: (D, p) float32, orthonormal columns.
    cell_rows: (p + 1, HW) float32: rows 0..p-1 = a_k = B^T x_k, row p = e_k >= ||x_k - B a_k||.
    block_rows: (2p + 1, nb) float32: per block the midpoint and half-width of its a_k box
        (rows 0..p-1 and p..2p-1) and the largest e_k (row 2p), so one product
        [b, |b|, u] @ block_rows bounds every block.
    map_hw: (H, W) cells.
    prunes: False once the bound failed on this map, or if a column is provably longer than 1.
    stats: query / candidate-cell / fallback counters (diagnostics).
    """

    basis_dp: NDArray[np.float32]
    cell_rows: NDArray[np.float32]
    block_rows: NDArray[np.float32]
    map_hw: tuple[int, int]
    prunes: bool = True
    stats: dict[str, int] | None = None

    def __post_init__(self) -> None:
        if self.stats is None:
            self.stats = {"calls": 0, "candidates": 0, "fallbacks": 0}


def summarize(reid_map_dhw: NDArray[np.float32], map_hw: tuple[int, int] | None = None,
              basis_dp: NDArray[np.float32] | None = None) -> MapSummary:
    """The pruned path's summary of a (D, HW) map with column norms <= 1 (computed afresh;
    :func:`frame_summary` keeps one per ``ReidFrame``). map_hw: (H, W) with H * W = HW
    (default: one row of cells). basis_dp: a (D, p) orthonormal basis to use (e.g. the
    previous frame's: maps change slowly) instead of estimating one; any orthonormal basis
    keeps the bound exact, a good one prunes more.

    Cost: one (p x D) @ (D x HW) product (one pass over the map), a few passes over the
    (p + 1, HW) coordinates and, without ``basis_dp``, a basis from ``_BASIS_RUNS`` runs of
    cells.
    """
    x = reid_map_dhw
    d, hw = x.shape
    h, w = map_hw if map_hw is not None else (1, hw)
    if h * w != hw:
        raise ValueError(f"map_hw {map_hw} does not match a map of {hw} cells")
    if basis_dp is not None and basis_dp.shape[0] == d:
        basis = np.ascontiguousarray(basis_dp, dtype=np.float32)
    else:
        basis = _dominant_basis(x, min(RANK, d))
    p = basis.shape[1]
    rows = np.empty((p + 1, hw), np.float32)
    np.matmul(np.ascontiguousarray(basis.T), x, out=rows[:p])
    e2 = np.einsum("ph,ph->h", rows[:p], rows[:p])
    # ||a_k|| > 1 proves a column longer than 1 (contract broken): never prune on this map.
    unit = bool(e2.max(initial=0.0) <= 1.0 + NORM_TOL)
    # e_k^2 = ||x_k||^2 - ||a_k||^2 <= 1 + tol - ||a_k||^2 (float32 sums: a few 1e-7 off)
    np.subtract(1.0 + NORM_TOL, e2, out=e2)
    np.maximum(e2, 0.0, out=e2)
    e2 += NORM_TOL
    np.sqrt(e2, out=rows[p])
    lo, hi = _block_extremes(rows.reshape(p + 1, h, w))
    block = np.empty((2 * p + 1, lo.shape[1]), np.float32)
    np.add(lo[:p], hi[:p], out=block[:p])
    block[:p] *= 0.5
    np.subtract(hi[:p], lo[:p], out=block[p:2 * p])
    block[p:2 * p] *= 0.5
    block[2 * p] = hi[p]
    return MapSummary(basis, rows, block, (h, w), unit)


def _block_extremes(v_chw: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(C, H, W) -> per ``BLOCK`` x ``BLOCK`` block of cells the minimum and maximum, each
    (C, ceil(H / BLOCK) * ceil(W / BLOCK)) in row-major block order (edges padded by
    replication). Reductions over whole rows first: contiguous, so fast in NumPy."""
    c, h, w = v_chw.shape
    nh, nw = -(-h // BLOCK), -(-w // BLOCK)
    if (nh * BLOCK, nw * BLOCK) != (h, w):
        v_chw = np.pad(v_chw, ((0, 0), (0, nh * BLOCK - h), (0, nw * BLOCK - w)), mode="edge")
    v = v_chw.reshape(c, nh, BLOCK, nw * BLOCK)
    lo, hi = v[:, :, 0].copy(), v[:, :, 0].copy()
    for i in range(1, BLOCK):
        np.minimum(lo, v[:, :, i], out=lo)
        np.maximum(hi, v[:, :, i], out=hi)
    lo4, hi4 = lo.reshape(c, nh, nw, BLOCK), hi.reshape(c, nh, nw, BLOCK)
    lo, hi = lo4[..., 0].copy(), hi4[..., 0].copy()
    for i in range(1, BLOCK):
        np.minimum(lo, lo4[..., i], out=lo)
        np.maximum(hi, hi4[..., i], out=hi)
    return lo.reshape(c, -1), hi.reshape(c, -1)


def cells_of_blocks(blocks: NDArray[np.intp], map_hw: tuple[int, int]) -> NDArray[np.intp]:
    """(K,) block indices (row-major over ceil(H / BLOCK) x ceil(W / BLOCK) blocks) -> the
    flat indices of their cells inside the map, ascending."""
    h, w = map_hw
    nw = -(-w // BLOCK)
    by, bx = np.divmod(np.asarray(blocks, np.intp), nw)
    off = np.arange(BLOCK)
    ys = (by[:, None, None] * BLOCK + off[None, :, None])
    xs = (bx[:, None, None] * BLOCK + off[None, None, :])
    inside = (ys < h) & (xs < w)
    ys, xs = np.broadcast_arrays(ys, xs)
    return np.sort((ys * w + xs)[inside])


def frame_summary(reid: ReidFrame, basis_dp: NDArray[np.float32] | None = None) -> MapSummary:
    """The summary of ``reid``'s map, computed once (with ``basis_dp`` if given, see
    :func:`summarize`) and kept on the frame (``reid.derived``)."""
    s = reid.derived.get(SUMMARY_KEY)
    if s is None:
        s = reid.derived[SUMMARY_KEY] = summarize(reid.reid_map_dhw, reid.map_hw, basis_dp)
    return s


def _dominant_basis(x: NDArray[np.float32], p: int) -> NDArray[np.float32]:
    """(D, p) float32 orthonormal basis close to the top-p left singular subspace of x.

    Sampled from contiguous runs of cells (cache friendly), three subspace iterations on the
    sample's (D, D) Gram matrix from a fixed start, then a float64 QR. Any orthonormal basis
    keeps the bound valid; a better one only prunes more.
    """
    d, hw = x.shape
    run = min(_BASIS_RUN, hw)
    starts = np.linspace(0, hw - run, min(_BASIS_RUNS, max(1, hw // run))).astype(np.intp)
    sample = x[:, (starts[:, None] + np.arange(run)).ravel()]
    gram = (sample @ sample.T).astype(np.float64)
    y = gram[:, np.linspace(0, d - 1, min(d, p + 4)).astype(np.intp)] + np.eye(d, min(d, p + 4))
    for _ in range(3):
        y, _ = np.linalg.qr(gram @ y)
    basis, _ = np.linalg.qr(y[:, :p])
    return np.ascontiguousarray(basis, dtype=np.float32)


def _break_ties(q: NDArray[np.float32], x: NDArray[np.float32], rows: NDArray[np.intp],
                cells: NDArray[np.intp], vals: NDArray[np.float32]
                ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Pick each query's peak among (row, cell, float32 value) triples that cover every cell
    within ``TIE_TOL`` of its maximum (rows ascending and each of 0..M-1 present; cells
    ascending within a row).

    float32 BLAS rounds the same column differently by an ulp depending on where it sits in
    a block, so near-ties are re-scored in float64 with one fixed summation order (identical
    columns -> identical values) and resolved to the lowest flat index: the result no longer
    depends on blocking, and both paths agree.
    """
    m = q.shape[0]
    first = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])     # rows: 0..m-1, ascending
    best = np.maximum.reduceat(vals, first)
    tol = TIE_TOL * np.sqrt(np.einsum("md,md->m", q, q))
    keep = vals >= (best - tol)[rows]
    rows, cells, vals = rows[keep], cells[keep], vals[keep]
    first = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    out_cells, out_vals = cells[first].copy(), vals[first].copy()
    if len(rows) > m:                                  # some query has several near-maxima
        count = np.diff(np.r_[first, len(rows)])
        sel = np.flatnonzero(count[rows] > 1)
        r, c = rows[sel], cells[sel]
        v64 = (x[:, c].astype(np.float64) * q[r].T.astype(np.float64)).sum(axis=0)
        order = np.lexsort((c, -v64, r))               # by row, value desc, cell asc
        lead = order[np.r_[True, r[order][1:] != r[order][:-1]]]
        out_cells[r[lead]] = c[lead]
        out_vals[r[lead]] = v64[lead].astype(np.float32)
    return out_cells, out_vals


def _dense_argmax(q: NDArray[np.float32], x: NDArray[np.float32], block_cells: int | None
                  ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Full product over column blocks; per block the cells within ``TIE_TOL`` of the running
    maximum are kept for ``_break_ties``."""
    m, hw = q.shape[0], x.shape[1]
    if block_cells is None:
        block_cells = max(MIN_BLOCK_CELLS, TILE_FLOATS // m)
    best = np.full(m, -np.inf, np.float32)
    tol = (TIE_TOL * np.sqrt(np.einsum("md,md->m", q, q))).astype(np.float32)[:, None]
    rows = np.arange(m)
    tile = np.empty((m, min(block_cells, hw)), np.float32)
    found: list[tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float32]]] = []
    for start in range(0, hw, block_cells):
        stop = min(start + block_cells, hw)
        sim = tile[:, : stop - start]
        np.matmul(q, x[:, start:stop], out=sim)
        arg = sim.argmax(axis=1)
        val = sim[rows, arg]
        np.maximum(best, val, out=best)
        thr = best - tol[:, 0]
        hit = np.flatnonzero(val >= thr)
        found.append((hit, arg[hit] + start, val[hit]))
        sim[hit, arg[hit]] = -np.inf                   # a second near-maximum in this block?
        again = np.flatnonzero(sim.max(axis=1) >= thr)
        if again.size:
            r, c = np.nonzero(sim[again] >= thr[again, None])
            found.append((again[r], c + start, sim[again[r], c]))
    r, c, v = (np.concatenate(a) for a in zip(*found))
    order = np.lexsort((c, r))
    return _break_ties(q, x, r[order], c[order], v[order])


def _seeds(hint_cells: NDArray[np.intp] | None, ub: NDArray[np.float32], map_hw: tuple[int, int]
           ) -> NDArray[np.intp]:
    """(M, S) seed cells: the 3 x 3 cells around each hint, else the cells of the block with
    the highest bound."""
    h, w = map_hw
    if hint_cells is not None:
        y, x = np.divmod(np.asarray(hint_cells, np.intp), w)
        off = np.arange(-1, 2)
        ys = np.clip(y[:, None, None] + off[None, :, None], 0, h - 1)
        xs = np.clip(x[:, None, None] + off[None, None, :], 0, w - 1)
        return (ys * w + xs).reshape(len(y), -1)
    by, bx = np.divmod(ub.argmax(axis=1), -(-w // BLOCK))
    off = np.arange(BLOCK)
    ys = np.minimum(by[:, None, None] * BLOCK + off[None, :, None], h - 1)
    xs = np.minimum(bx[:, None, None] * BLOCK + off[None, None, :], w - 1)
    return (ys * w + xs).reshape(len(by), -1)


def _pruned_argmax(q: NDArray[np.float32], x: NDArray[np.float32], s: MapSummary,
                   hint_cells: NDArray[np.intp] | None, block_cells: int | None
                   ) -> tuple[NDArray[np.intp], NDArray[np.float32]] | None:
    """Two-level branch and bound (module doc); None when no query could be pruned.

    Queries whose bound keeps too many blocks (or that are not finite) are answered by the
    dense path on their own.
    """
    m = q.shape[0]
    p, nb = s.basis_dp.shape[1], s.block_rows.shape[1]
    qn = np.sqrt(np.einsum("md,md->m", q, q, dtype=np.float64))
    qaug = np.empty((m, 2 * p + 1), np.float32)          # [b, |b|, u]
    np.matmul(q, s.basis_dp, out=qaug[:, :p])
    np.abs(qaug[:, :p], out=qaug[:, p:2 * p])
    u2 = qn * qn - np.einsum("mp,mp->m", qaug[:, :p], qaug[:, :p], dtype=np.float64)
    qaug[:, 2 * p] = np.sqrt(np.maximum(u2, 0.0) + NORM_TOL * qn * qn + 1e-30)
    ub = qaug @ s.block_rows                              # (M, nb) block bounds
    seeds = _seeds(hint_cells, ub, s.map_hw)
    lower = np.einsum("md,dms->ms", q, x[:, seeds]).max(axis=1)   # exact: <= the maximum
    thr = (lower - MARGIN * qn).astype(np.float32)
    keep = ub >= thr[:, None]
    ok = np.isfinite(thr) & (keep.sum(axis=1) <= FALLBACK_FRACTION * nb)
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return None
    cells = cells_of_blocks(np.flatnonzero(keep[rows].any(axis=0)), s.map_hw)
    qcell = np.concatenate([qaug[rows, :p], qaug[rows, 2 * p:]], axis=1)          # [b, u]
    cell_ub = qcell @ s.cell_rows[:, cells]
    cells = cells[(cell_ub >= thr[rows, None]).any(axis=0)]
    if cells.size == 0:                # cannot happen for finite queries; stay exact anyway
        return None
    s.stats["candidates"] += int(cells.size) * rows.size
    out_cells = np.empty(m, np.intp)
    out_sim = np.empty(m, np.float32)
    qr = q[rows]
    out_cells[rows], out_sim[rows] = _exact_on(qr, x, cells, qn[rows])
    rest = np.flatnonzero(~ok)
    if rest.size:
        out_cells[rest], out_sim[rest] = _dense_argmax(q[rest], x, block_cells)
    return out_cells, out_sim


def _exact_on(q: NDArray[np.float32], x: NDArray[np.float32], cells: NDArray[np.intp],
              qn: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Peak cell and similarity of each query over the (ascending) ``cells`` only: the float32
    product; where a query has several cells within ``TIE_TOL`` of its maximum, those are
    re-scored in float64 exactly as ``_break_ties`` does (from the same gathered columns) and
    the highest wins, ties to the lowest flat index."""
    cols = x[:, cells]
    sim = q @ cols
    best = sim.max(axis=1)
    near = sim >= (best - TIE_TOL * qn.astype(np.float32))[:, None]
    out_cells, out_sim = cells[sim.argmax(axis=1)], best
    multi = np.flatnonzero(near.sum(axis=1) > 1)
    if multi.size:
        r, k = np.nonzero(near[multi])                 # row-major: cells ascending per row
        rows = multi[r]
        v64 = (cols[:, k].astype(np.float64) * q[rows].T.astype(np.float64)).sum(axis=0)
        order = np.lexsort((k, -v64, r))               # by row, value desc, cell asc
        lead = order[np.r_[True, r[order][1:] != r[order][:-1]]]
        out_cells[rows[lead]] = cells[k[lead]]
        out_sim[rows[lead]] = v64[lead].astype(np.float32)
    return out_cells, out_sim


def _check(queries_md: NDArray[np.floating], reid_map_dhw: NDArray[np.float32], method: str
           ) -> NDArray[np.float32]:
    q = np.ascontiguousarray(queries_md, dtype=np.float32)
    if q.ndim != 2 or q.shape[1] != reid_map_dhw.shape[0]:
        raise ValueError(f"queries: expected shape (M, {reid_map_dhw.shape[0]}) to match the ReID "
                         f"map's channels, got {tuple(q.shape)}")
    if method not in METHODS:
        raise ValueError(f"unknown response method {method!r} (expected one of {', '.join(METHODS)})")
    return q


def argmax_cells(queries_md: NDArray[np.floating], reid_map_dhw: NDArray[np.float32],
                 block_cells: int | None = None, method: str = "auto",
                 summary: MapSummary | None = None, hint_cells: NDArray[np.intp] | None = None,
                 map_hw: tuple[int, int] | None = None
                 ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Flat argmax cell (M,) and peak similarity (M,) of (M, D) queries over a (D, HW) map.

    method: "dense" (full product), "pruned" (bound + exact candidates; needs column norms
    <= 1, falls back to dense when the bound prunes too little) or "auto" (pruned when a
    ``summary`` is given or M >= ``MIN_QUERIES_TO_SUMMARIZE``). All give the same cells.
    summary: this map's :func:`summarize` (else computed here for map_hw (H, W), not kept).
    hint_cells: (M,) flat cells where each peak is expected (speed only).
    """
    q = _check(queries_md, reid_map_dhw, method)
    if summary is None and method != "dense" and q.shape[0] and reid_map_dhw.shape[1] and (
            method == "pruned" or q.shape[0] >= MIN_QUERIES_TO_SUMMARIZE):
        summary = summarize(reid_map_dhw, map_hw)
    cells, sim, _ = _argmax(q, reid_map_dhw, method, summary, hint_cells, block_cells)
    return cells, sim


def _argmax(q: NDArray[np.float32], x: NDArray[np.float32], method: str,
            summary: MapSummary | None, hint_cells: NDArray[np.intp] | None,
            block_cells: int | None = None
            ) -> tuple[NDArray[np.intp], NDArray[np.float32], bool | None]:
    """(cells, similarity, pruned?): pruned? is None when the bound was not tried (dense
    asked for, or no summary)."""
    m, hw = q.shape[0], x.shape[1]
    if m == 0 or hw == 0:
        return np.zeros(m, np.intp), np.full(m, -np.inf, np.float32), None
    if method == "dense" or summary is None:
        return (*_dense_argmax(q, x, block_cells), None)
    if not summary.prunes:
        return (*_dense_argmax(q, x, block_cells), False)
    summary.stats["calls"] += 1
    out = _pruned_argmax(q, x, summary, hint_cells, block_cells)
    if out is not None:
        return (*out, True)
    summary.stats["fallbacks"] += 1
    summary.prunes = False
    return (*_dense_argmax(q, x, block_cells), False)


class ResponseEngine:
    """Response peaks for one tracker: the method and the speed-only adaptation state.

    method "auto" (default): the pruned path on maps that are already summarised or when
    there are at least ``MIN_QUERIES_TO_SUMMARIZE`` queries; after ``FAIL_STREAK`` maps in a row
    on which the bound pruned too little, the next ``SKIP_MAPS`` maps go dense without a
    summary. "dense" / "pruned" force a path. Every choice gives the same peaks. A new map's
    summary reuses the basis of the last one (re-estimated every ``BASIS_REFRESH`` maps and
    after a map the bound could not prune): maps of one sequence change slowly.
    """

    def __init__(self, method: str = "auto") -> None:
        if method not in METHODS:
            raise ValueError(f"unknown response method {method!r} (expected one of {', '.join(METHODS)})")
        self.method = method
        self.streak = 0
        self.skip = 0
        self.basis: NDArray[np.float32] | None = None
        self.basis_uses = 0

    def peaks(self, queries_md: NDArray[np.floating], reid: ReidFrame,
              hint_px: NDArray[np.floating] | None = None) -> Peaks:
        """Peaks of (M, D) query embeddings over ``reid``'s map, in image pixels.

        hint_px: (M, 2) image-pixel (x, y) where each peak is expected (speed only).
        """
        if len(queries_md) == 0:
            return Peaks.empty()
        x = reid.reid_map_dhw
        q = _check(queries_md, x, self.method)
        m = q.shape[0]
        summary = reid.derived.get(SUMMARY_KEY)
        method = self.method
        if method == "auto" and summary is None:
            if m < MIN_QUERIES_TO_SUMMARIZE or self.skip > 0:
                self.skip = max(0, self.skip - (m >= MIN_QUERIES_TO_SUMMARIZE))
                method = "dense"
        if method != "dense" and summary is None:
            reuse = self.basis if self.basis_uses < BASIS_REFRESH else None
            summary = frame_summary(reid, reuse)
            self.basis, self.basis_uses = summary.basis_dp, (self.basis_uses + 1 if reuse is not None
                                                             else 1)
        hints = None if hint_px is None else reid.image_to_cells(hint_px)
        cells, sim, pruned = _argmax(q, x, method, summary, hints)
        if pruned is True:
            self.streak = 0
        elif pruned is False:
            self.basis = None
        if pruned is False and method == "auto":
            self.streak += 1
            if self.streak >= FAIL_STREAK:
                self.streak, self.skip = 0, SKIP_MAPS
        return Peaks(reid.cells_to_image(cells), cells, sim)


def response_peaks(queries_md: NDArray[np.floating], reid: ReidFrame, method: str = "auto",
                   hint_px: NDArray[np.floating] | None = None) -> Peaks:
    """Peaks of (M, D) query embeddings over ``reid.reid_map_dhw``, in image pixels (a fresh
    :class:`ResponseEngine`; the frame's summary is computed once and kept on the frame)."""
    return ResponseEngine(method).peaks(queries_md, reid, hint_px)
