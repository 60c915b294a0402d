"""Letterbox pre-processing: the table look-up input tensor against OpenCV's blob functions
(the previous implementation, and what NanoDet/FairMOT-style code uses) bit for bit."""
from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import input_lut, letterbox, to_input_tensor


def _meta(mean: tuple[float, float, float], std: tuple[float, float, float], scale: float,
          order: str) -> ModelMeta:
    """The four normalisation fields of a ModelMeta (all that pre-processing reads)."""
    return SimpleNamespace(input_mean=mean, input_std=std, input_scale=scale,  # type: ignore[return-value]
                           channel_order=order)


def _blob(img: np.ndarray, meta: ModelMeta) -> np.ndarray:
    params = cv2.dnn.Image2BlobParams()
    scale = float(meta.input_scale)
    params.scalefactor = tuple(scale / float(s) for s in meta.input_std) + (0.0,)
    params.mean = tuple(float(m) / scale for m in meta.input_mean) + (0.0,)
    params.swapRB = meta.channel_order == "RGB"
    params.ddepth = cv2.CV_32F
    return cv2.dnn.blobFromImageWithParams(img, params)


@pytest.mark.parametrize("mean,std,scale,order", [
    ((103.53, 116.28, 123.675), (57.375, 57.12, 58.395), 1.0, "BGR"),     # NanoDet (coco model)
    ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1 / 255.0, "RGB"),                 # FairMOT (synth model)
    ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225), 1 / 255.0, "RGB"),     # ImageNet on [0, 1]
])
def test_lut_tensor_equals_opencv_blob_bit_for_bit(mean, std, scale, order) -> None:
    meta = _meta(mean, std, scale, order)
    img = np.random.default_rng(0).integers(0, 256, (37, 53, 3), np.uint8)
    img[0, :3] = [[0, 0, 0], [255, 255, 255], [1, 128, 254]]
    got = to_input_tensor(img, meta)
    assert got.shape == (1, 3, 37, 53) and got.dtype == np.float32
    np.testing.assert_array_equal(got, _blob(img, meta))
    # hand value: channel 0 of the input is B for BGR, R (image channel 2) for RGB
    src = 0 if order == "BGR" else 2
    want = np.float32((np.float32(img[0, 2, src]) - np.float32(mean[0] / scale))
                      * np.float32(scale / std[0]))
    assert got[0, 0, 0, 2] == want
    np.testing.assert_array_equal(to_input_tensor(img, meta, input_lut(meta)), got)


def test_letterbox_pads_symmetrically_and_maps_back() -> None:
    img = np.full((720, 1280, 3), 200, np.uint8)
    boxed, lb = letterbox(img, (416, 736), pad_value=0.0)
    assert boxed.shape == (416, 736, 3)
    assert lb.ratio == pytest.approx(0.575) and (lb.pad_x, lb.pad_y) == (0.0, 1.0)
    assert boxed[0].max() == 0 and boxed[415].max() == 0 and boxed[1:415].min() == 200
    np.testing.assert_allclose(lb.input_to_image(np.array([[736.0, 415.0]])), [[1280.0, 720.0]])
