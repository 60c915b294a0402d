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
