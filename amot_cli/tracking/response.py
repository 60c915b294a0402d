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
* **pruned** (branch and bound with a per-cell low-rank bound) -- ReID maps are nearly low rank
  (one frame's cells are mostly background). Per map, once (``summarize``, cached on the map
  array and shared by the forward direction at t and the backward direction at t+1): an
  orthonormal basis B (D, p) of the map's dominant subspace, each cell's coordinates
  a_k = B^T x_k and an upper bound e_k >= ||x_k - B a_k||. For a query q with b = B^T q and
  u >= ||q - B b||, Cauchy-Schwarz on the residuals gives q.x_k <= b.a_k + u e_k -- a
  (p+1)-term dot product per cell. A lower bound L on the max comes from the exact response
  at the query's best approximate cells; only cells with bound >= L - margin can hold the
  argmax, and the (few) union of those cells is evaluated exactly with the same BLAS product
  as the dense path. When the bound keeps more than ``FALLBACK_FRACTION`` of the cells the
  dense path runs instead (and the map is marked so later queries skip the bound).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import ReidFrame

TILE_FLOATS = 1 << 19
MIN_BLOCK_CELLS = 2048
RANK = 16                  # p, dimension of the per-map subspace of the bound
BOUND_CHUNK = 2048         # cells per tile of the bound pass
FALLBACK_FRACTION = 0.25   # union of candidate cells above this share of HW -> dense
MIN_QUERIES_TO_SUMMARIZE = 16   # fewer queries on an unsummarised map -> dense (~RANK)
NORM_TOL = 1e-5            # slack on ||x_k|| <= 1 and on float32 orthonormality of B
MARGIN = 1e-4              # relative slack of the bound test (float32 rounding)
TIE_TOL = 2e-5             # relative: float32 values this close are re-scored (float64)
_BASIS_RUNS, _BASIS_RUN = 8, 96   # the basis is estimated from 8 runs of 96 cells
_LB_STRIDE = 4             # the lower bound's coarse scan looks at every 4th cell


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
    """Per-map data of the pruned path (one (D, HW) map; p = min(RANK, D)).

    basis_dp: (D, p) float32, orthonormal columns.
    bound_rows: (p + 2, HW) float32: rows 0..p-1 = a_k = B^T x_k, row p = e_k >= ||x_k - B a_k||,
        row p+1 = 1 (so one product [b, u, -L] @ bound_rows gives bound - L per cell).
    coarse_rows: (p, ceil(HW / _LB_STRIDE)) float32, B^T x_k of every ``_LB_STRIDE``-th cell.
    prunes: False once the bound failed on this map (later calls go dense at once).
    stats: call / candidate-cell / fallback counters (diagnostics).
    """

    basis_dp: NDArray[np.float32]
    bound_rows: NDArray[np.float32]
    coarse_rows: NDArray[np.float32]
    prunes: bool = True
    stats: dict[str, int] = field(default_factory=lambda: {"calls": 0, "candidates": 0,
                                                           "fallbacks": 0})


_SUMMARIES: dict[int, tuple[weakref.ref, MapSummary]] = {}
# speed-only state (never affects results): after FAIL_STREAK maps in a row on which the bound
# pruned too little, "auto" skips summarising the next SKIP_MAPS maps, then tries again
FAIL_STREAK, SKIP_MAPS = 3, 30
_ADAPT = {"streak": 0, "skip": 0}


def cached_summary(reid_map_dhw: NDArray[np.float32]) -> MapSummary | None:
    """The summary already computed for this map array, if any (maps are treated as immutable)."""
    hit = _SUMMARIES.get(id(reid_map_dhw))
    if hit is not None and hit[0]() is reid_map_dhw:
        return hit[1]
    return None


def summarize(reid_map_dhw: NDArray[np.float32]) -> MapSummary:
    """Compute (or fetch) the pruned path's summary of a (D, HW) map with column norms <= 1.

    Cost: one (p x D) @ (D x HW) product plus a basis from ``_BASIS_RUNS`` runs of cells; the
    summary lives as long as the map array (weakly keyed), so a pipeline may call this early,
    e.g. in the detection stage.
    """
    hit = cached_summary(reid_map_dhw)
    if hit is not None:
        return hit
    x = reid_map_dhw
    d, hw = x.shape
    p = min(RANK, d)
    basis = _dominant_basis(x, p)
    rows = np.empty((p + 2, hw), np.float32)
    np.matmul(np.ascontiguousarray(basis.T), x, out=rows[:p])
    # e_k^2 = ||x_k||^2 - ||a_k||^2 <= 1 + tol - ||a_k||^2 (float32 sums: a few 1e-7 off)
    e2 = np.einsum("ph,ph->h", rows[:p], rows[:p])
    # ||a_k|| > 1 proves a column longer than 1 (contract broken): never prune on this map.
    # (Columns longer than 1 but mostly outside the subspace go unnoticed: the contract holds
    # for every map the detector makes, ``decode.normalise_columns``.)
    unit = bool(e2.max(initial=0.0) <= 1.0 + NORM_TOL)
    np.subtract(1.0 + NORM_TOL, e2, out=e2)
    np.maximum(e2, 0.0, out=e2)
    e2 += NORM_TOL
    np.sqrt(e2, out=rows[p])
    rows[p + 1] = 1.0
    summary = MapSummary(basis, rows, np.ascontiguousarray(rows[:p, ::_LB_STRIDE]), unit)
    key = id(reid_map_dhw)
    _SUMMARIES[key] = (weakref.ref(reid_map_dhw), summary)
    weakref.finalize(reid_map_dhw, _SUMMARIES.pop, key, None)
    return summary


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
    within ``TIE_TOL`` of its maximum (cells ascending within a row).

    float32 BLAS rounds the same column differently by an ulp depending on where it sits in
    a block, so near-ties are re-scored in float64 with one fixed summation order (identical
    columns -> identical values) and resolved to the lowest flat index: the result no longer
    depends on blocking, and both paths agree.
    """
    m = q.shape[0]
    best = np.full(m, -np.inf, np.float32)
    np.maximum.at(best, rows, vals)
    tol = TIE_TOL * np.sqrt(np.einsum("md,md->m", q, q))
    keep = vals >= best[rows] - tol[rows]
    rows, cells, vals = rows[keep], cells[keep], vals[keep]
    first = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    out_cells, out_vals = cells[first].copy(), vals[first].copy()
    if len(rows) > m:                                  # some query has several near-maxima
        multi = np.flatnonzero(np.diff(np.r_[first, len(rows)]) > 1)
        sel = np.flatnonzero(np.isin(rows, multi))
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


def _lower_bound(q: NDArray[np.float32], x: NDArray[np.float32], s: MapSummary,
                 qb: NDArray[np.float32]) -> NDArray[np.float32]:
    """(M,) exact responses at each query's best approximate cell (b.a_k on every
    ``_LB_STRIDE``-th cell, then the 7 flat neighbours of that cell): lower bounds on the maxima."""
    hw = x.shape[1]
    centre = (qb @ s.coarse_rows).argmax(axis=1) * _LB_STRIDE
    near = np.clip(centre[:, None] + np.arange(-3, 4), 0, hw - 1)          # (M, 7)
    vals = np.einsum("md,dmk->mk", q, x[:, near])
    return vals.max(axis=1)


def _pruned_argmax(q: NDArray[np.float32], x: NDArray[np.float32], s: MapSummary
                   ) -> tuple[NDArray[np.intp], NDArray[np.float32]] | None:
    """Branch and bound with the low-rank bound; None when it keeps too many cells."""
    m, hw = q.shape[0], x.shape[1]
    p = s.basis_dp.shape[1]
    qn2 = np.einsum("md,md->m", q, q, dtype=np.float64)
    qaug = np.empty((m, p + 2), np.float32)
    np.matmul(q, s.basis_dp, out=qaug[:, :p])
    u2 = qn2 - np.einsum("mp,mp->m", qaug[:, :p], qaug[:, :p], dtype=np.float64)
    qaug[:, p] = np.sqrt(np.maximum(u2, 0.0) + NORM_TOL * qn2 + 1e-30)
    qaug[:, p + 1] = MARGIN * np.sqrt(qn2) - _lower_bound(q, x, s, qaug[:, :p])
    budget = int(FALLBACK_FRACTION * hw)
    tile = np.empty((m, min(BOUND_CHUNK, hw)), np.float32)
    col_max = np.empty(tile.shape[1], np.float32)
    found: list[NDArray[np.intp]] = []
    n_found = 0
    for start in range(0, hw, BOUND_CHUNK):
        stop = min(start + BOUND_CHUNK, hw)
        excess = tile[:, : stop - start]             # bound - (L - margin), (M, cells)
        np.matmul(qaug, s.bound_rows[:, start:stop], out=excess)
        cols = np.flatnonzero(np.max(excess, axis=0, out=col_max[: stop - start]) >= 0.0)
        if cols.size:
            found.append(cols + start)
            n_found += cols.size
            if n_found > budget:
                return None
    if not found:                      # only with NaN queries: let the dense path decide
        return None
    s.stats["candidates"] += n_found
    union = np.concatenate(found)      # ascending: tiles in order, columns sorted in a tile
    sim = q @ x[:, union]
    best = sim.max(axis=1)
    tol = TIE_TOL * np.sqrt(qn2).astype(np.float32)
    r, k = np.nonzero(sim >= (best - tol)[:, None])   # row-major: cells ascending per row
    return _break_ties(q, x, r, union[k], sim[r, k])


def argmax_cells(queries_md: NDArray[np.floating], reid_map_dhw: NDArray[np.float32],
                 block_cells: int | None = None, method: str = "auto"
                 ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Flat argmax cell (M,) and peak similarity (M,) of (M, D) queries over a (D, HW) map.

    method: "dense" (full product), "pruned" (bound + exact candidates; needs column norms
    <= 1, falls back to dense when the bound prunes too little) or "auto" (pruned when the
    map is already summarised or M >= ``MIN_QUERIES_TO_SUMMARIZE``). All give the same cells.
    """
    q = np.ascontiguousarray(queries_md, dtype=np.float32)
    m = q.shape[0]
    hw = reid_map_dhw.shape[1]
    if q.shape[1] != reid_map_dhw.shape[0]:
        raise ValueError(f"query dim {q.shape[1]} != ReID map dim {reid_map_dhw.shape[0]}")
    if method not in ("auto", "dense", "pruned"):
        raise ValueError(f"unknown method {method!r}")
    if m == 0 or hw == 0:
        return np.zeros(m, np.intp), np.full(m, -np.inf, np.float32)
    x = reid_map_dhw
    if method != "dense":
        s = cached_summary(x)
        if s is None and method == "auto":
            if m < MIN_QUERIES_TO_SUMMARIZE or _ADAPT["skip"] > 0:
                _ADAPT["skip"] = max(0, _ADAPT["skip"] - (m >= MIN_QUERIES_TO_SUMMARIZE))
                return _dense_argmax(q, x, block_cells)
        if s is None:
            s = summarize(x)
        if s.prunes:
            s.stats["calls"] += 1
            out = _pruned_argmax(q, x, s)
            if out is not None:
                _ADAPT["streak"] = 0
                return out
            s.stats["fallbacks"] += 1
            s.prunes = False
            _ADAPT["streak"] += 1
            if _ADAPT["streak"] >= FAIL_STREAK:
                _ADAPT["streak"], _ADAPT["skip"] = 0, SKIP_MAPS
    return _dense_argmax(q, x, block_cells)


def response_peaks(queries_md: NDArray[np.floating], reid: ReidFrame, method: str = "auto"
                   ) -> Peaks:
    """Peaks of (M, D) query embeddings over ``reid.reid_map_dhw``, in image pixels."""
    if len(queries_md) == 0:
        return Peaks.empty()
    cells, sim = argmax_cells(queries_md, reid.reid_map_dhw, method=method)
    return Peaks(reid.cells_to_image(cells), cells, sim)
