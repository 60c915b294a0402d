"""Letterbox pre-processing of a frame into the network input tensor.

Matches the released FairMOT/AMOT code: keep aspect ratio, resize with INTER_AREA, pad
with ``pad_value`` to the model's (H, W), then ``(pixels * scale - mean) / std``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.model_meta import ModelMeta


@dataclass(frozen=True)
class Letterbox:
    """Maps network-input pixels back to original-image pixels.

    ``image_xy = (input_xy - (pad_x, pad_y)) / ratio``.
    """

    ratio: float
    pad_x: float
    pad_y: float

    def input_to_image(self, xy: NDArray[np.float32]) -> NDArray[np.float32]:
        """(..., 2) input-pixel coordinates -> (..., 2) original-image pixels."""
        out = np.asarray(xy, dtype=np.float32).copy()
        out[..., 0] = (out[..., 0] - self.pad_x) / self.ratio
        out[..., 1] = (out[..., 1] - self.pad_y) / self.ratio
        return out


def letterbox(image_bgr: NDArray[np.uint8], input_hw: tuple[int, int],
              pad_value: float = 127.5) -> tuple[NDArray[np.uint8], Letterbox]:
    """Resize (H, W, 3) ``image_bgr`` into ``input_hw`` keeping aspect; returns image + mapping."""
    h, w = image_bgr.shape[:2]
    th, tw = input_hw
    ratio = min(th / h, tw / w)
    nw, nh = round(w * ratio), round(h * ratio)
    pad_x, pad_y = (tw - nw) / 2.0, (th - nh) / 2.0
    resized = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_AREA)
    top, bottom = round(pad_y - 0.1), round(pad_y + 0.1)
    left, right = round(pad_x - 0.1), round(pad_x + 0.1)
    pad = (pad_value, pad_value, pad_value)
    boxed = cv2.copyMakeBorder(resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=pad)
    return boxed, Letterbox(ratio=ratio, pad_x=float(left), pad_y=float(top))


def to_input_tensor(boxed_bgr: NDArray[np.uint8], meta: ModelMeta) -> NDArray[np.float32]:
    """(H, W, 3) letterboxed BGR uint8 -> (1, 3, H, W) float32 as the model expects."""
    rgb = meta.channel_order == "RGB"
    if not any(meta.input_mean) and all(s == 1.0 for s in meta.input_std):
        # one C pass: channel swap, scale, HWC -> NCHW (4x faster than the NumPy path below)
        return cv2.dnn.blobFromImage(boxed_bgr, scalefactor=float(meta.input_scale), swapRB=rgb)
    # (pixels * scale - mean) / std == (pixels - mean / scale) * (scale / std): one C pass too
    # (3.4x faster than the NumPy expression, equal to 2.4e-7 on NanoDet's normalisation)
    scale = float(meta.input_scale)
    params = cv2.dnn.Image2BlobParams()
    params.scalefactor = tuple(scale / float(s) for s in meta.input_std) + (0.0,)
    params.mean = tuple(float(m) / scale for m in meta.input_mean) + (0.0,)
    params.swapRB = rgb
    params.ddepth = cv2.CV_32F
    return cv2.dnn.blobFromImageWithParams(boxed_bgr, params)


def preprocess(image_bgr: NDArray[np.uint8], meta: ModelMeta) -> tuple[NDArray[np.float32], Letterbox]:
    """Frame -> ((1, 3, H, W) input tensor, letterbox mapping) for a contract model."""
    boxed, lb = letterbox(image_bgr, meta.input_hw, meta.pad_value)
    return to_input_tensor(boxed, meta), lb
