"""The vectorised Kalman filter against the textbook equations with explicit F, H, Q, R."""
from __future__ import annotations

import numpy as np

from amot_cli.tracking import kalman

WP, WV = 1 / 20, 1 / 160


def _textbook_predict(x, p):
    f = np.eye(8)
    for i in range(4):
        f[i, i + 4] = 1.0
    h = x[3]
    q = np.diag(np.square([WP * h, WP * h, 1e-2, WP * h, WV * h, WV * h, 1e-5, WV * h]))
    return f @ x, f @ p @ f.T + q


def _textbook_update(x, p, z):
    hm = np.zeros((4, 8))
    hm[:, :4] = np.eye(4)
    h = x[3]
    r = np.diag(np.square([WP * h, WP * h, 1e-1, WP * h]))
    s = hm @ p @ hm.T + r
    k = p @ hm.T @ np.linalg.inv(s)
    return x + k @ (z - hm @ x), (np.eye(8) - k @ hm) @ p


def _tracks(rng, m=5):
    z = np.column_stack([rng.uniform(0, 1000, m), rng.uniform(0, 600, m),
                         rng.uniform(0.3, 3, m), rng.uniform(10, 120, m)])
    return z


def test_initiate_matches_bytetrack_stds():
    z = np.array([[100.0, 50.0, 0.5, 40.0]])
    mean, cov = kalman.initiate(z)
    np.testing.assert_allclose(mean[0], [100, 50, 0.5, 40, 0, 0, 0, 0])
    std = [2 * WP * 40, 2 * WP * 40, 1e-2, 2 * WP * 40, 10 * WV * 40, 10 * WV * 40, 1e-5,
           10 * WV * 40]
    np.testing.assert_allclose(cov[0], np.diag(np.square(std)))


def test_predict_and_update_match_textbook_for_several_tracks():
    rng = np.random.default_rng(3)
    mean, cov = kalman.initiate(_tracks(rng))
    mean[:, 4:] = rng.normal(0, 2, (5, 4))       # give them velocities
    ref = [(mean[k].copy(), cov[k].copy()) for k in range(5)]
    for _ in range(3):
        mean, cov = kalman.predict(mean, cov)
        ref = [_textbook_predict(x, p) for x, p in ref]
        z = mean[:, :4] + rng.normal(0, 1.5, (5, 4)) * [1, 1, 0.01, 1]
        for k in range(5):
            np.testing.assert_allclose(mean[k], ref[k][0], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(cov[k], ref[k][1], rtol=1e-6, atol=1e-6)
        mean, cov = kalman.update(mean, cov, z)
        ref = [_textbook_update(x, p, z[k]) for k, (x, p) in enumerate(ref)]
        for k in range(5):
            np.testing.assert_allclose(mean[k], ref[k][0], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(cov[k], ref[k][1], rtol=1e-6, atol=1e-6)


def test_gating_distance_is_squared_mahalanobis():
    rng = np.random.default_rng(4)
    mean, cov = kalman.predict(*kalman.initiate(_tracks(rng, 3)))
    z = _tracks(rng, 4)
    d2 = kalman.gating_distance(mean, cov, z)
    assert d2.shape == (3, 4)
    hm = np.eye(4, 8)
    for i in range(3):
        h = mean[i, 3]
        s = hm @ cov[i] @ hm.T + np.diag(np.square([WP * h, WP * h, 1e-1, WP * h]))
        for j in range(4):
            d = z[j] - mean[i, :4]
            expected = d @ np.linalg.inv(s) @ d
            assert abs(d2[i, j] - expected) <= 1e-6 * max(1.0, expected)


def test_box_conversions_round_trip_and_empty():
    b = np.array([[10.0, 20.0, 40.0, 80.0]])
    xyah = kalman.xyxy_to_xyah(b)
    np.testing.assert_allclose(xyah, [[25, 50, 0.5, 60]])
    np.testing.assert_allclose(kalman.xyah_to_xyxy(xyah), b)
    m, c = kalman.predict(np.zeros((0, 8)), np.zeros((0, 8, 8)))
    assert m.shape == (0, 8) and c.shape == (0, 8, 8)
