"""CenterNet/FairMOT heatmap targets: the Gaussian radius of a box and its splat.

The training samples themselves come from :mod:`export.datasets` (sources) and
:mod:`export.pairs` (the pair sampler).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius (cells) so that a box shifted by it keeps IoU >= ``min_overlap``."""
    a1, b1 = 1, h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1 ** 2 - 4 * a1 * c1)) / 2
    a2, b2 = 4, 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2 ** 2 - 4 * a2 * c2)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def draw_gaussian(heatmap: NDArray[np.float32], cx: int, cy: int, radius: int) -> None:
    """Max-splat a 2D Gaussian (sigma = diameter / 6) centred on cell (cx, cy) into ``heatmap``."""
    d = 2 * radius + 1
    sigma = d / 6
    ys, xs = np.ogrid[-radius:radius + 1, -radius:radius + 1]
    g = np.exp(-(xs * xs + ys * ys) / (2 * sigma * sigma)).astype(np.float32)
    h, w = heatmap.shape
    left, right = min(cx, radius), min(w - cx, radius + 1)  # cells kept each side of the centre
    top, bottom = min(cy, radius), min(h - cy, radius + 1)
    if left + right <= 0 or top + bottom <= 0:
        return
    patch = heatmap[cy - top:cy + bottom, cx - left:cx + right]
    np.maximum(patch, g[radius - top:radius + bottom, radius - left:radius + right], out=patch)
