"""Cost formulas of SPEC §3-4 on small hand-computed cases."""
from __future__ import annotations

import numpy as np
import pytest

from amot_cli.tracking import costs


def test_iou_matrix_hand_values():
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10], [0, 0, 5, 5]], float)
    # overlaps: 50/150, none, identical, 25/100
    np.testing.assert_allclose(costs.iou_matrix(a, b), [[1 / 3, 0.0, 1.0, 0.25]])
    assert costs.iou_matrix(np.zeros((0, 4)), b).shape == (0, 4)


def test_appearance_cost_is_clipped_cosine_distance():
    t = np.array([[1.0, 0.0]], np.float32)
    d = np.array([[0.6, 0.8], [-1.0, 0.0], [1.0, 0.0]], np.float32)
    np.testing.assert_allclose(costs.appearance_cost(t, d), [[0.4, 2.0, 0.0]], atol=1e-6)
    # cos a hair above 1 (rounding) must give 0, not a negative cost
    assert costs.appearance_cost(t * 1.0000001, t).min() == 0.0


def test_forward_and_backward_distances_hand_values():
    q_trk = np.array([[0, 0], [10, 0]], float)        # M = 2 track peaks in frame t
    o_det = np.array([[3, 4], [10, 0]], float)        # N = 2 detection centres
    d_f = costs.pairwise_distance(q_trk, o_det)       # (M, N)
    np.testing.assert_allclose(d_f, [[5.0, 10.0], [np.sqrt(65.0), 0.0]])
    q_det = np.array([[0, 0], [6, 8]], float)         # detection peaks in frame t-1
    o_trk = np.array([[6, 8], [0, 0]], float)         # track centres
    d_b = costs.pairwise_distance(q_det, o_trk)       # (N, M)
    np.testing.assert_allclose(d_b, [[10.0, 0.0], [0.0, 10.0]])


def test_amc_cost_both_and_single_directions():
    d_f = np.array([[10.0, 40.0], [30.0, 0.0]])       # (M tracks, N dets)
    d_b = np.array([[15.0, 20.0], [25.0, 50.0]])      # (N dets, M tracks)
    # sigma 5 -> 2 sigma^2 = 50; D_f + D_b^T = [[25, 65], [50, 50]]
    both = costs.amc_cost(d_f, d_b, 5.0)
    np.testing.assert_allclose(both, [[1 - np.exp(-0.5), 1 - np.exp(-1.3)],
                                      [1 - np.exp(-1.0), 1 - np.exp(-1.0)]])
    np.testing.assert_allclose(both, [[0.393469, 0.727468], [0.632121, 0.632121]], atol=1e-6)
    fwd = costs.amc_cost(d_f, None, 5.0)              # D_f / 50 alone
    np.testing.assert_allclose(fwd, [[0.181269, 0.550671], [0.451188, 0.0]], atol=1e-6)
    bwd = costs.amc_cost(None, d_b, 5.0)              # D_b^T / 50 = [[.3, .5], [.4, 1]]
    np.testing.assert_allclose(bwd, [[0.259182, 0.393469], [0.329680, 0.632121]], atol=1e-6)
    with pytest.raises(ValueError):
        costs.amc_cost(None, None, 5.0)


def test_unified_cost_three_forms_hand_values():
    c_iou, c_app, c_amc = np.array([[0.5]]), np.array([[0.2]]), np.array([[0.4]])
    # form 1: 1 - (1 - .4*.5)(1 - .2) = 1 - .8*.8 = .36
    assert costs.unified_cost(c_iou, c_app, c_amc, 1)[0, 0] == pytest.approx(0.36)
    # form 2: 1 - (1 - .5)(1 - .4*.2) = 1 - .5*.92 = .54
    assert costs.unified_cost(c_iou, c_app, c_amc, 2)[0, 0] == pytest.approx(0.54)
    # form 3: 1 - (1 - .2)(1 - .08) = 1 - .736 = .264
    assert costs.unified_cost(c_iou, c_app, c_amc, 3)[0, 0] == pytest.approx(0.264)
    # no AMC: the baseline's C_App
    assert costs.unified_cost(c_iou, c_app, None, 1)[0, 0] == pytest.approx(0.2)
    with pytest.raises(ValueError):
        costs.unified_cost(c_iou, c_app, c_amc, 4)


def test_unconfirmed_cost_and_fuse_motion():
    assert costs.unconfirmed_cost(np.array([[0.5]]), np.array([[0.4]]))[0, 0] == pytest.approx(0.2)
    assert costs.unconfirmed_cost(np.array([[0.5]]), None)[0, 0] == pytest.approx(0.5)
    fused = costs.fuse_motion(np.array([[0.2, 0.2]]), np.array([[5.0, 10.0]]))
    assert fused[0, 0] == pytest.approx(0.98 * 0.2 + 0.02 * 5.0)   # 0.296
    assert np.isinf(fused[0, 1])                                    # 10 > chi2(4) 9.4877


def test_linear_assignment_respects_cost_limit():
    cost = np.array([[0.1, 0.9], [0.5, 0.7], [np.inf, 0.3]])
    m, ur, uc = costs.linear_assignment(cost, 0.6)
    assert sorted(map(tuple, m)) == [(0, 0), (2, 1)]
    assert list(ur) == [1] and list(uc) == []
    m, ur, uc = costs.linear_assignment(np.zeros((0, 3)), 0.6)
    assert m.shape == (0, 2) and list(uc) == [0, 1, 2]
