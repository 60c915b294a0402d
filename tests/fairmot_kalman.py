"""FairMOT's (deep_sort's) Kalman filter, one track at a time, for tests/fairmot_reference.py.

State (cx, cy, a, h, vcx, vcy, va, vh); std weights 1/20 (position) and 1/160 (velocity) of
the box height; aspect noise 1e-2 / 1e-5 (process), 1e-1 (measurement); Cholesky solves as in
FairMOT's ``kalman_filter.py``. Independent of ``amot_cli.tracking.kalman``.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray


class KalmanFilter:
    """xyah constant-velocity filter, one track at a time (FairMOT's / deep_sort's)."""

    def __init__(self) -> None:
        ndim, dt = 4, 1.0
        self._motion_mat = np.eye(2 * ndim)
        for i in range(ndim):
            self._motion_mat[i, ndim + i] = dt
        self._update_mat = np.eye(ndim, 2 * ndim)
        self._std_weight_position = 1.0 / 20
        self._std_weight_velocity = 1.0 / 160

    def initiate(self, measurement: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        mean = np.r_[measurement, np.zeros_like(measurement)]
        h = measurement[3]
        std = [2 * self._std_weight_position * h, 2 * self._std_weight_position * h, 1e-2,
               2 * self._std_weight_position * h, 10 * self._std_weight_velocity * h,
               10 * self._std_weight_velocity * h, 1e-5, 10 * self._std_weight_velocity * h]
        return mean, np.diag(np.square(std))

    def predict(self, mean: NDArray, covariance: NDArray) -> tuple[NDArray, NDArray]:
        h = mean[3]
        std_pos = [self._std_weight_position * h, self._std_weight_position * h, 1e-2,
                   self._std_weight_position * h]
        std_vel = [self._std_weight_velocity * h, self._std_weight_velocity * h, 1e-5,
                   self._std_weight_velocity * h]
        motion_cov = np.diag(np.square(np.r_[std_pos, std_vel]))
        mean = np.dot(mean, self._motion_mat.T)
        covariance = np.linalg.multi_dot((self._motion_mat, covariance, self._motion_mat.T))
        return mean, covariance + motion_cov

    def project(self, mean: NDArray, covariance: NDArray) -> tuple[NDArray, NDArray]:
        h = mean[3]
        std = [self._std_weight_position * h, self._std_weight_position * h, 1e-1,
               self._std_weight_position * h]
        innovation_cov = np.diag(np.square(std))
        mean = np.dot(self._update_mat, mean)
        covariance = np.linalg.multi_dot((self._update_mat, covariance, self._update_mat.T))
        return mean, covariance + innovation_cov

    def update(self, mean: NDArray, covariance: NDArray, measurement: NDArray
               ) -> tuple[NDArray, NDArray]:
        projected_mean, projected_cov = self.project(mean, covariance)
        chol, lower = scipy.linalg.cho_factor(projected_cov, lower=True, check_finite=False)
        gain = scipy.linalg.cho_solve((chol, lower), np.dot(covariance, self._update_mat.T).T,
                                      check_finite=False).T
        innovation = measurement - projected_mean
        new_mean = mean + np.dot(innovation, gain.T)
        new_cov = covariance - np.linalg.multi_dot((gain, projected_cov, gain.T))
        return new_mean, new_cov

    def gating_distance(self, mean: NDArray, covariance: NDArray, measurements: NDArray
                        ) -> NDArray:
        mean, covariance = self.project(mean, covariance)
        d = measurements - mean
        factor = np.linalg.cholesky(covariance)
        # FairMOT: scipy.linalg.solve_triangular(factor, d.T, lower=True); the same solve
        # (scipy's threaded BLAS makes that call ~100x slower on a busy machine)
        z = np.linalg.solve(factor, d.T)
        return np.sum(z * z, axis=0)
