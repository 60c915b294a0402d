"""benchmarks/peak_cells.py: each object's best box sorted into found / misplaced / none, with
where its peak was (hand-built head outputs)."""
from __future__ import annotations

import numpy as np

from benchmarks.peak_cells import frame_counts


def test_peak_cells_hand_values() -> None:
    # a 6 x 8 map at stride 4, one class (pedestrian, VisDrone 1), outputs after the sigmoid
    hm, reg, wh = np.zeros((1, 1, 6, 8), np.float32), np.zeros((1, 2, 6, 8), np.float32), np.zeros((1, 2, 6, 8), np.float32)
    # A: centre (10, 10) px = cell (2, 2), 8 x 16 px; its peak is one cell right, in (3, 2), and
    # the regression there points back: offset (-0.5, 0.5), size 2 x 4 cells -> the exact box
    hm[0, 0, 2, 3], reg[0, :, 2, 3], wh[0, :, 2, 3] = 0.9, (-0.5, 0.5), (2, 4)
    # B: centre (22, 14) = cell (5, 3), 8 x 8 px; peak in its centre cell but a 4 x 4 px box:
    # IoU 16 / 64 = 0.25 -> misplaced, and the centre cell's box is that same box
    hm[0, 0, 3, 5], reg[0, :, 3, 5], wh[0, :, 3, 5] = 0.8, (0.5, 0.5), (1, 1)
    # C: centre (30, 22) = cell (7, 5), no peak near it -> none; a peak at 0.3 is below 0.4
    hm[0, 0, 5, 1] = 0.3
    gt = np.array([[6, 2, 14, 18], [18, 10, 26, 18], [28, 20, 32, 24]], np.float64)
    c = frame_counts({"hm": hm, "reg": reg, "wh": wh}, True, {1: 0}, 4, gt, np.array([1, 1, 1]))
    assert c[("pedestrian", "objects")] == 3
    assert c[("pedestrian", "found")] == 1 and c[("pedestrian", "found off-centre")] == 1
    assert c[("pedestrian", "misplaced")] == 1 and c[("pedestrian", "misplaced, peak off-centre")] == 0
    assert c[("pedestrian", "misplaced, centre-cell box IoU >= 0.5")] == 0
    assert c[("pedestrian", "none")] == 1
    assert c[("pedestrian", "misplaced off-centre, box fits a neighbour better")] == 0
    # boxes regressed at the cells themselves: none at A's, B's and C's centre cells; of the
    # 3 x 4 cells next to them (C's right and lower ones are off the map: 10), only A's right one
    assert c[("pedestrian", "centre-cell boxes IoU >= 0.5")] == 0
    assert c[("pedestrian", "4-neighbour cells")] == 10 and c[("pedestrian", "4-neighbour boxes IoU >= 0.5")] == 1
    # D: a second pedestrian one cell left of A, centre (6, 10): A's peak and box are closer to A,
    # so D is misplaced (IoU 4 x 16 / (2 x 128 - 64) = 1/3) from a peak that is A's
    two = np.vstack([gt, [[2, 2, 10, 18]]])
    c = frame_counts({"hm": hm, "reg": reg, "wh": wh}, True, {1: 0}, 4, two, np.array([1, 1, 1, 1]))
    assert c[("pedestrian", "misplaced")] == 2 and c[("pedestrian", "misplaced, peak off-centre")] == 1
    assert c[("pedestrian", "misplaced off-centre, box fits a neighbour better")] == 1
    # give B's centre cell the right size: it is found there, from its own cell
    wh[0, :, 3, 5] = (2, 2)
    c = frame_counts({"hm": hm, "reg": reg, "wh": wh}, True, {1: 0}, 4, gt, np.array([1, 1, 1]))
    assert c[("pedestrian", "found")] == 2 and c[("pedestrian", "found off-centre")] == 1
    # a class the model lacks is not counted
    assert not frame_counts({"hm": hm, "reg": reg, "wh": wh}, True, {1: 0}, 4, gt, np.array([4, 4, 4]))
