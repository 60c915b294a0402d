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


def input_lut(meta: ModelMeta) -> NDArray[np.float32]:
    """(3, 256) float32: row c maps a uint8 value of the *input* tensor's channel c (after the
    optional BGR -> RGB swap) to ``(v - mean_c / scale) * (scale / std_c)``, computed in float32
    in the order OpenCV's ``blobFromImageWithParams`` uses, so the table reproduces its blob
    bit for bit (``tests/test_preprocess.py``)."""
    scale = float(meta.input_scale)       # mean / scale and scale / std in double, then float32
    mean = (np.asarray(meta.input_mean, np.float64) / scale).astype(np.float32)
    factor = (scale / np.asarray(meta.input_std, np.float64)).astype(np.float32)
    v = np.arange(256, dtype=np.float32)
    return ((v[None, :] - mean[:, None]) * factor[:, None]).astype(np.float32)


def to_input_tensor(boxed_bgr: NDArray[np.uint8], meta: ModelMeta,
                    lut_c256: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
    """(H, W, 3) letterboxed BGR uint8 -> (1, 3, H, W) float32 as the model expects.

    One table look-up per pixel and channel (``cv2.LUT`` on each uint8 plane, written straight
    into its NCHW plane): 2x faster than ``cv2.dnn.blobFromImageWithParams`` and equal to it bit
    for bit. lut_c256: :func:`input_lut` of ``meta`` (computed here when not given).
    """
    lut = input_lut(meta) if lut_c256 is None else lut_c256
    h, w = boxed_bgr.shape[:2]
    out = np.empty((1, 3, h, w), np.float32)
    planes = cv2.split(np.ascontiguousarray(boxed_bgr))
    order = (2, 1, 0) if meta.channel_order == "RGB" else (0, 1, 2)
    for c, src in enumerate(order):
        cv2.LUT(planes[src], lut[c], dst=out[0, c])
    return out


def preprocess(image_bgr: NDArray[np.uint8], meta: ModelMeta,
               lut_c256: NDArray[np.float32] | None = None) -> tuple[NDArray[np.float32], Letterbox]:
    """Frame -> ((1, 3, H, W) input tensor, letterbox mapping) for a contract model
    (lut_c256: :func:`input_lut` of ``meta``, to skip rebuilding it per frame)."""
    boxed, lb = letterbox(image_bgr, meta.input_hw, meta.pad_value)
    return to_input_tensor(boxed, meta, lut_c256), lb
