"""Constant-velocity Kalman filter on (cx, cy, aspect, h), vectorised over tracks.

State x = [cx, cy, a, h, vcx, vcy, va, vh] (image pixels, a = w/h, pixels per frame).
Noise follows ByteTrack/FairMOT: std weights 1/20 (position) and 1/160 (velocity), scaled by
the box height h. All functions take stacked means (M, 8) and covariances (M, 8, 8) and
return new arrays (no in-place change of the inputs).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

STD_POSITION = 1.0 / 20.0
STD_VELOCITY = 1.0 / 160.0
#: chi-square 0.95 quantile for 4 degrees of freedom (FairMOT's gating threshold).
CHI2_95_4DOF = 9.4877

_F = np.eye(8)
_F[:4, 4:] = np.eye(4)  # dt = 1 frame
_H = np.eye(4, 8)


def xyxy_to_xyah(boxes_xyxy: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, 4) x1 y1 x2 y2 -> (N, 4) cx cy a h (image pixels, a = w / h)."""
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    w = b[:, 2] - b[:, 0]
    h = b[:, 3] - b[:, 1]
    return np.stack([b[:, 0] + w / 2, b[:, 1] + h / 2, w / np.maximum(h, 1e-6), h], axis=1)


def xyah_to_xyxy(xyah: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, >=4) cx cy a h ... -> (N, 4) x1 y1 x2 y2."""
    x = np.asarray(xyah, dtype=np.float64).reshape(-1, xyah.shape[-1])
    w = x[:, 2] * x[:, 3]
    h = x[:, 3]
    return np.stack([x[:, 0] - w / 2, x[:, 1] - h / 2, x[:, 0] + w / 2, x[:, 1] + h / 2], axis=1)


def initiate(measurements_xyah: NDArray[np.floating]) -> tuple[NDArray[np.float64],
                                                                 NDArray[np.float64]]:
    """(M, 4) first measurements -> means (M, 8) (zero velocity), covariances (M, 8, 8)."""
    z = np.asarray(measurements_xyah, dtype=np.float64).reshape(-1, 4)
    mean = np.concatenate([z, np.zeros_like(z)], axis=1)
    h = z[:, 3]
    std = np.stack([2 * STD_POSITION * h, 2 * STD_POSITION * h, np.full_like(h, 1e-2),
                    2 * STD_POSITION * h, 10 * STD_VELOCITY * h, 10 * STD_VELOCITY * h,
                    np.full_like(h, 1e-5), 10 * STD_VELOCITY * h], axis=1)
    cov = _diag(std ** 2)
    return mean, cov


def predict(mean: NDArray[np.float64], cov: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One step: x' = F x, P' = F P F^T + Q, Q = diag(std(h)^2). (M,8),(M,8,8) in and out."""
    if mean.shape[0] == 0:
        return mean.copy(), cov.copy()
    h = mean[:, 3]
    std = np.stack([STD_POSITION * h, STD_POSITION * h, np.full_like(h, 1e-2),
                    STD_POSITION * h, STD_VELOCITY * h, STD_VELOCITY * h,
                    np.full_like(h, 1e-5), STD_VELOCITY * h], axis=1)
    new_mean = mean @ _F.T
    new_cov = _F @ cov @ _F.T + _diag(std ** 2)
    return new_mean, new_cov


def project(mean: NDArray[np.float64], cov: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Measurement space: (M, 4) H x and (M, 4, 4) S = H P H^T + R, R = diag(std(h)^2)."""
    h = mean[:, 3]
    std = np.stack([STD_POSITION * h, STD_POSITION * h, np.full_like(h, 1e-1),
                    STD_POSITION * h], axis=1)
    return mean[:, :4].copy(), cov[:, :4, :4] + _diag(std ** 2)


def update(mean: NDArray[np.float64], cov: NDArray[np.float64],
           measurements_xyah: NDArray[np.floating]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Correct M tracks with M measurements (row k with row k): K = P H^T S^-1,
    x' = x + K (z - H x), P' = P - K S K^T. Returns (M, 8), (M, 8, 8)."""
    if mean.shape[0] == 0:
        return mean.copy(), cov.copy()
    z = np.asarray(measurements_xyah, dtype=np.float64).reshape(-1, 4)
    proj_mean, s = project(mean, cov)
    pht = cov[:, :, :4]                                   # P H^T, (M, 8, 4)
    gain = np.linalg.solve(s, pht.transpose(0, 2, 1)).transpose(0, 2, 1)  # S symmetric
    innovation = z - proj_mean
    new_mean = mean + np.einsum("mij,mj->mi", gain, innovation)
    new_cov = cov - gain @ s @ gain.transpose(0, 2, 1)
    return new_mean, new_cov


def gating_distance(mean: NDArray[np.float64], cov: NDArray[np.float64],
                    measurements_xyah: NDArray[np.floating]) -> NDArray[np.float64]:
    """Squared Mahalanobis distance (M tracks, N measurements) in xyah measurement space."""
    z = np.asarray(measurements_xyah, dtype=np.float64).reshape(-1, 4)
    if mean.shape[0] == 0 or z.shape[0] == 0:
        return np.zeros((mean.shape[0], z.shape[0]))
    proj_mean, s = project(mean, cov)
    d = z[None, :, :] - proj_mean[:, None, :]            # (M, N, 4)
    sol = np.linalg.solve(s, d.transpose(0, 2, 1))       # (M, 4, N) = S^-1 d
    return np.einsum("mnk,mkn->mn", d, sol)


def _diag(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, K) -> (M, K, K) diagonal matrices."""
    m, k = values.shape
    out = np.zeros((m, k, k))
    idx = np.arange(k)
    out[:, idx, idx] = values
    return out
