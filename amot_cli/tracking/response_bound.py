"""The pruned response path's per-map summary and its two-level upper bound.

See :mod:`amot_cli.tracking.response` for the method. Per map (D, HW) with column norms
<= 1: an orthonormal basis B (D, p), each cell's coordinates a_k = B^T x_k and e_k >=
||x_k - B a_k||, and per ``BLOCK`` x ``BLOCK`` block of cells the box of its a_k and its
largest e_k. For a query q (b = B^T q, u >= ||q - B b||): q.x_k <= b.a_k + u e_k <=
b.mid + |b|.half + u e_max. Everything here only bounds; exactness is kept by evaluating
the surviving cells exactly (``response._exact_on``). Any orthonormal basis keeps the bound
valid; a better one prunes more.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import ReidFrame

RANK = 8                   # p, dimension of the per-map subspace of the bound
BLOCK = 4                  # the coarse bound works on BLOCK x BLOCK blocks of cells
FALLBACK_FRACTION = 0.25   # candidate blocks of a query / cells above this share -> dense
TOP_BLOCKS = 4             # second lower bound of a poorly bounded query: its best blocks
NORM_TOL = 1e-5            # slack on ||x_k|| <= 1 and on float32 orthonormality of B
MARGIN = 1e-4              # relative slack of the bound test (float32 rounding)
_BASIS_RUNS, _BASIS_RUN = 8, 96   # the basis is estimated from 8 runs of 96 cells
SUMMARY_KEY = "response_summary"  # where frame_summary keeps a frame's summary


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
    dy, dx = np.divmod(np.arange(BLOCK * BLOCK), BLOCK)
    ys = by[:, None] * BLOCK + dy
    xs = bx[:, None] * BLOCK + dx
    return np.sort((ys * w + xs)[(ys < h) & (xs < w)])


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


def _block_seed_cells(blocks: NDArray[np.intp], map_hw: tuple[int, int]) -> NDArray[np.intp]:
    """(..., K) block indices -> (..., K * BLOCK^2) flat cells of each (clipped to the map:
    edge blocks repeat cells, which is harmless for a lower bound)."""
    h, w = map_hw
    by, bx = np.divmod(np.asarray(blocks, np.intp), -(-w // BLOCK))
    off = np.arange(BLOCK)
    ys = np.minimum(by[..., None, None] * BLOCK + off[:, None], h - 1)
    xs = np.minimum(bx[..., None, None] * BLOCK + off[None, :], w - 1)
    return (ys * w + xs).reshape(*by.shape[:-1], -1)


def candidate_cells(q: NDArray[np.float32], x: NDArray[np.float32], s: MapSummary,
                    hint_cells: NDArray[np.intp] | None
                    ) -> tuple[NDArray[np.bool_], NDArray[np.intp]] | None:
    """The two-level bound for M queries (M, D) over the map x (D, HW) summarised by ``s``.

    Returns (ok (M,) bool: the queries the bound pruned, cells (K,) ascending: every cell that
    can hold the maximum of an ``ok`` query -- a superset of each one's cells within ``MARGIN``
    of its maximum), or None when no query is ``ok`` or the cells are more than
    ``FALLBACK_FRACTION`` of the map (one dense pass is then cheaper than the gather).

    The lower bound of a query is its exact best over the seed cells (hint, else best block);
    a query whose bound still keeps more than ``FALLBACK_FRACTION`` of the blocks gets a second
    lower bound from its ``TOP_BLOCKS`` highest-bound blocks, and is not ``ok`` if that does
    not help either (or it is not finite).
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
    budget = FALLBACK_FRACTION * nb
    kept = np.count_nonzero(keep, axis=1)
    bad = np.flatnonzero(kept > budget)
    if bad.size and nb > TOP_BLOCKS:                     # a second, better lower bound
        top = np.argpartition(-ub[bad], TOP_BLOCKS - 1, axis=1)[:, :TOP_BLOCKS]
        cells2 = _block_seed_cells(top, s.map_hw)
        lower2 = np.einsum("md,dms->ms", q[bad], x[:, cells2]).max(axis=1)
        thr[bad] = np.maximum(thr[bad], (lower2 - MARGIN * qn[bad]).astype(np.float32))
        keep[bad] = ub[bad] >= thr[bad, None]
        kept[bad] = np.count_nonzero(keep[bad], axis=1)
    ok = np.isfinite(thr) & (kept <= budget)
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return None
    cells = cells_of_blocks(np.flatnonzero(keep[rows].any(axis=0)), s.map_hw)
    qcell = np.concatenate([qaug[rows, :p], qaug[rows, 2 * p:]], axis=1)          # [b, u]
    cell_ub = qcell @ s.cell_rows[:, cells]
    cells = cells[(cell_ub >= thr[rows, None]).any(axis=0)]
    if cells.size == 0 or cells.size > FALLBACK_FRACTION * x.shape[1]:
        return None                    # (no cell: impossible for finite queries; stay exact)
    s.stats["candidates"] += int(cells.size) * rows.size
    return ok, cells
