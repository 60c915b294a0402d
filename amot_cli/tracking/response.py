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
* **pruned** (branch and bound, two levels; the bound is ``response_bound``) -- ReID maps are
  nearly low rank (one frame's cells are mostly background). Per map, once
  (:func:`summarize`; :func:`frame_summary` keeps it on the ``ReidFrame``, so the forward
  direction at t and the backward one at t+1 share it): an orthonormal basis B (D, p) of the
  map's dominant subspace, each cell's coordinates a_k = B^T x_k and a bound
  e_k >= ||x_k - B a_k||; and per ``BLOCK`` x ``BLOCK`` block of cells the box [lo, hi] of
  its a_k and the largest e_k. For a query q with b = B^T q and u >= ||q - B b||,
  Cauchy-Schwarz on the residuals gives q.x_k <= b.a_k + u e_k <= b.mid + |b|.half + u e_max
  over a block. A lower bound L on the maximum comes from the exact response at a few seed
  cells (the 3 x 3 cells around the caller's hint -- where the peak is expected, e.g. a
  track's predicted centre -- else the block with the highest bound); only blocks whose bound
  reaches L - margin, then only their cells whose bound does, can hold the argmax, and those
  (few) cells, the union over the queries, are evaluated exactly with the same BLAS product as
  the dense path. A query whose bound keeps too much gets a second lower bound from its best
  blocks, then goes dense on its own; when no query could be pruned (or the union is more than
  ``FALLBACK_FRACTION`` of the map) the dense path runs and the map is marked so later
  queries skip the bound.

No module-level state: a summary belongs to its map (``ReidFrame.derived``), the adaptive
"stop summarising maps the bound cannot prune" counters belong to a :class:`ResponseEngine`
(one per tracker). Hints and adaptation only change the speed, never a result.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import ReidFrame
from amot_cli.tracking.response_bound import (  # noqa: F401  (re-exported: the bound's knobs)
    BLOCK, FALLBACK_FRACTION, MARGIN, NORM_TOL, RANK, SUMMARY_KEY, MapSummary, candidate_cells,
    cells_of_blocks, frame_summary, summarize)

TILE_FLOATS = 1 << 19
MIN_BLOCK_CELLS = 2048
MIN_QUERIES_TO_SUMMARIZE = 8    # fewer queries on an unsummarised map -> dense
TIE_TOL = 2e-5             # relative: float32 values this close are re-scored (float64)
# speed-only adaptation of ResponseEngine: after FAIL_STREAK maps in a row on which the bound
# pruned too little, "auto" skips summarising the next SKIP_MAPS maps, then tries again
FAIL_STREAK, SKIP_MAPS = 3, 30
BASIS_REFRESH = 10         # ResponseEngine re-estimates the basis every this many maps
# speed-only: "auto" keeps a running cost per query of each path and takes the cheaper one on
# a new map, re-timing the other once every RETIME_MAPS maps (the bound pays on low-rank maps
# such as a JDE network's, not on e.g. a colour + features appearance map of 263 channels)
RETIME_MAPS, COST_DECAY = 16, 0.8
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


def _pruned_argmax(q: NDArray[np.float32], x: NDArray[np.float32], s: MapSummary,
                   hint_cells: NDArray[np.intp] | None, block_cells: int | None
                   ) -> tuple[NDArray[np.intp], NDArray[np.float32]] | None:
    """Two-level branch and bound (module doc); None when no query could be pruned.

    The queries the bound pruned are evaluated exactly on the union of their candidate cells;
    the others (few, poorly bounded) by the dense path on their own.
    """
    found = candidate_cells(q, x, s, hint_cells)
    if found is None:
        return None
    ok, cells = found
    rows, rest = np.flatnonzero(ok), np.flatnonzero(~ok)
    qn = np.sqrt(np.einsum("md,md->m", q[rows], q[rows], dtype=np.float64))
    out_cells = np.empty(q.shape[0], np.intp)
    out_sim = np.empty(q.shape[0], np.float32)
    out_cells[rows], out_sim[rows] = _exact_on(q[rows], x, cells, qn)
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
    after a map the bound could not prune): maps of one sequence change slowly. "auto" also
    times both paths (seconds per query, summaries included, a running mean) and on a new map
    takes the cheaper, trying the other once every ``RETIME_MAPS`` maps.
    """

    def __init__(self, method: str = "auto") -> None:
        if method not in METHODS:
            raise ValueError(f"unknown response method {method!r} (expected one of {', '.join(METHODS)})")
        self.method = method
        self.streak = 0
        self.skip = 0
        self.basis: NDArray[np.float32] | None = None
        self.basis_uses = 0
        self.cost_s: dict[str, float] = {}   # path -> running seconds per query
        self.new_maps = 0

    def _timed_choice(self) -> str:
        """The path "auto" takes on a new map: an untimed one first, then the cheaper, and the
        dearer one every ``RETIME_MAPS`` maps."""
        self.new_maps += 1
        for path in ("pruned", "dense"):
            if path not in self.cost_s:
                return path
        cheap, dear = sorted(self.cost_s, key=self.cost_s.__getitem__)
        return dear if self.new_maps % RETIME_MAPS == 0 else cheap

    def _record(self, path: str, seconds_per_query: float) -> None:
        old = self.cost_s.get(path)
        self.cost_s[path] = seconds_per_query if old is None else (
            COST_DECAY * old + (1.0 - COST_DECAY) * seconds_per_query)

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
        t0 = time.perf_counter()
        summary = reid.derived.get(SUMMARY_KEY)
        method = self.method
        if method == "auto" and summary is None:
            if m < MIN_QUERIES_TO_SUMMARIZE or self.skip > 0:
                self.skip = max(0, self.skip - (m >= MIN_QUERIES_TO_SUMMARIZE))
                method = "dense"
            elif self._timed_choice() == "dense":
                method = "dense"
        if method != "dense" and summary is None:
            reuse = self.basis if self.basis_uses < BASIS_REFRESH else None
            summary = frame_summary(reid, reuse)
            self.basis, self.basis_uses = summary.basis_dp, (self.basis_uses + 1 if reuse is not None
                                                             else 1)
        hints = None if hint_px is None else reid.image_to_cells(hint_px)
        cells, sim, pruned = _argmax(q, x, method, summary, hints)
        if self.method == "auto" and m >= MIN_QUERIES_TO_SUMMARIZE:
            self._record("dense" if pruned is None else "pruned", (time.perf_counter() - t0) / m)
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
