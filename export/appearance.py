"""A dense appearance (``id``) map for detectors whose graph has none, as a torch module.

AMC and MTC search each object's embedding over the whole map of the next frame, so the map
must tell one object from another *and* from the background on real pixels. Measured on real
footage (OpenCV's ``vtest.avi``; ``benchmarks/reid.py`` and ``models/README.md``): the
detector's own stride-8 features localise an object well but confuse people with each other
(everyone is a "person"); a training-free colour layout tells people apart by their clothes.
Their concatenation was the best of the candidates measured, and it is what
:class:`AppearanceMap` builds:

- **colour layout**: the input's mean colour per ``stride`` x ``stride`` cell, smoothed by a
  ``smooth`` x ``smooth`` box filter, then the values of a ``window_hw`` neighbourhood of cells
  stacked (3 * wh * ww channels) — a small, blurred colour template of what surrounds each
  cell, taken from the already mean/std-normalised input (so its values are signed and the
  cosine is informative);
- **detector features** (optional): a [1, C, H/stride, W/stride] feature map of the detector,
  L2-normalised per cell;
- both parts L2-normalised per cell, the colour part weighted by ``colour_weight``, and
  concatenated; the runtime L2-normalises the result again.

Everything is fixed arithmetic (pooling, padding, slicing): nothing is learnt, and the map runs
inside the exported ONNX graph as an ``id`` output.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass(frozen=True)
class AppearanceConfig:
    """Shape of the appearance map. Sizes in cells of ``stride`` input pixels."""

    stride: int = 8
    window_hw: tuple[int, int] = (9, 5)  # neighbourhood of cells stacked into the descriptor
    smooth: int = 3                      # box filter over cell colours before stacking (odd)
    colour_weight: float = 2.0           # weight of the colour part against the features
    use_features: bool = True

    def colour_dim(self) -> int:
        return 3 * self.window_hw[0] * self.window_hw[1]


class AppearanceMap(nn.Module):
    """images [1, 3, H, W] (+ features [1, C, H/s, W/s]) -> id map [1, D, H/s, W/s].

    D = 3 * wh * ww (+ C with features). H and W must be multiples of ``stride``.
    """

    def __init__(self, config: AppearanceConfig = AppearanceConfig()) -> None:
        super().__init__()
        if config.smooth % 2 == 0 or config.window_hw[0] % 2 == 0 or config.window_hw[1] % 2 == 0:
            raise ValueError("smooth and window sizes must be odd")
        self.config = config

    def colour_layout(self, images: Tensor) -> Tensor:
        cfg = self.config
        cells = F.avg_pool2d(images, cfg.stride)
        if cfg.smooth > 1:
            cells = F.avg_pool2d(cells, cfg.smooth, 1, cfg.smooth // 2, count_include_pad=False)
        wh, ww = cfg.window_hw
        h, w = cells.shape[2], cells.shape[3]
        padded = F.pad(cells, (ww // 2, ww // 2, wh // 2, wh // 2), mode="replicate")
        return torch.cat([padded[:, :, dy:dy + h, dx:dx + w]
                          for dy in range(wh) for dx in range(ww)], dim=1)

    def forward(self, images: Tensor, features: Tensor | None = None) -> Tensor:
        colour = F.normalize(self.colour_layout(images), dim=1) * self.config.colour_weight
        if not self.config.use_features:
            return colour
        if features is None:
            raise ValueError("this appearance map needs the detector's features")
        return torch.cat([F.normalize(features, dim=1), colour], dim=1)
