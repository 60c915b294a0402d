"""Dense appearance responses: where in a ReID map is each query embedding most similar?

For M queries (M, D) and a map E (D, H*W) with L2-normalised columns, the cosine response is
the (M x D) @ (D x HW) product; its argmax along the cells gives each query's peak cell,
mapped to image pixels (sub-cell ``reg`` offset and letterbox undone) by
``ReidFrame.cells_to_image``. float32 throughout (float16 has no BLAS path in NumPy).

The product is computed over column blocks so the (M, block) similarity tile stays in
cache (about ``TILE_FLOATS`` floats, at least ``MIN_BLOCK_CELLS`` cells: few queries -> one
call, fewer BLAS calls also means fewer thread hand-offs when the cores are contended); the
result is identical to one full matmul + argmax (ties resolve to the lowest flat index).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import ReidFrame

TILE_FLOATS = 1 << 19
MIN_BLOCK_CELLS = 2048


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


def argmax_cells(queries_md: NDArray[np.floating], reid_map_dhw: NDArray[np.float32],
                 block_cells: int | None = None
                 ) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Flat argmax cell (M,) and peak similarity (M,) of (M, D) queries over a (D, HW) map."""
    q = np.ascontiguousarray(queries_md, dtype=np.float32)
    m = q.shape[0]
    hw = reid_map_dhw.shape[1]
    if q.shape[1] != reid_map_dhw.shape[0]:
        raise ValueError(f"query dim {q.shape[1]} != ReID map dim {reid_map_dhw.shape[0]}")
    if m == 0 or hw == 0:
        return np.zeros(m, np.intp), np.full(m, -np.inf, np.float32)
    if block_cells is None:
        block_cells = max(MIN_BLOCK_CELLS, TILE_FLOATS // m)
    best = np.full(m, -np.inf, np.float32)
    cells = np.zeros(m, np.intp)
    rows = np.arange(m)
    tile = np.empty((m, min(block_cells, hw)), np.float32)
    for start in range(0, hw, block_cells):
        stop = min(start + block_cells, hw)
        sim = tile[:, : stop - start]
        np.matmul(q, reid_map_dhw[:, start:stop], out=sim)
        arg = sim.argmax(axis=1)
        val = sim[rows, arg]
        better = val > best
        best[better] = val[better]
        cells[better] = arg[better] + start
    return cells, best


def response_peaks(queries_md: NDArray[np.floating], reid: ReidFrame) -> Peaks:
    """Peaks of (M, D) query embeddings over ``reid.reid_map_dhw``, in image pixels."""
    if len(queries_md) == 0:
        return Peaks.empty()
    cells, sim = argmax_cells(queries_md, reid.reid_map_dhw)
    return Peaks(reid.cells_to_image(cells), cells, sim)
