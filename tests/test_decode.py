"""Letterbox and head decoding against hand-computed values."""
from __future__ import annotations

import numpy as np
import pytest

from amot_cli.detect.decode import decode_heads, peak_nms
from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import Letterbox, letterbox, preprocess


def test_letterbox_1280x720_into_384x672() -> None:
    img = np.zeros((720, 1280, 3), np.uint8)
    boxed, lb = letterbox(img, (384, 672))
    # ratio = min(384/720, 672/1280) = 0.525 -> 672x378, 6 rows of padding split 3/3
    assert boxed.shape == (384, 672, 3)
    assert lb.ratio == pytest.approx(0.525) and lb.pad_x == 0 and lb.pad_y == 3
    assert boxed[0, 0, 0] == 128 and boxed[3, 0, 0] == 0  # 127.5 padding rounds to 128
    np.testing.assert_allclose(lb.input_to_image(np.array([[0.0, 3.0], [672.0, 381.0]])),
                               [[0, 0], [1280, 720]], atol=1e-4)


def test_preprocess_rgb_scale_layout() -> None:
    meta = ModelMeta(input_hw=(32, 32), classes=("car",))
    img = np.zeros((32, 32, 3), np.uint8)
    img[..., 0] = 255  # blue in BGR
    x, _ = preprocess(img, meta)
    assert x.shape == (1, 3, 32, 32) and x.dtype == np.float32
    assert x[0, 2].max() == pytest.approx(1.0) and x[0, 0].max() == 0.0  # blue is channel 2 in RGB


@pytest.mark.parametrize("order", ["BGR", "RGB"])
def test_preprocess_mean_std_per_channel(order: str) -> None:
    # images = (pixels * scale - mean) / std per channel of the model's order, by hand
    meta = ModelMeta(input_hw=(32, 32), classes=("car",), channel_order=order, input_scale=0.5,
                     input_mean=(10.0, 20.0, 30.0), input_std=(2.0, 4.0, 8.0), pad_value=0.0)
    img = np.zeros((32, 32, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 100, 120, 200          # B, G, R
    x, _ = preprocess(img, meta)
    pix = (100, 120, 200) if order == "BGR" else (200, 120, 100)
    want = [(p * 0.5 - m) / s for p, m, s in zip(pix, (10, 20, 30), (2, 4, 8))]
    np.testing.assert_allclose(x[0, :, 5, 5], want, rtol=1e-6)   # 20, 10, 8.75 for BGR


def _outputs(h: int = 8, w: int = 16, classes: int = 2, dim: int = 4, wh_ch: int = 2) -> dict:
    out = {"hm": np.zeros((1, classes, h, w), np.float32), "wh": np.zeros((1, wh_ch, h, w), np.float32),
           "reg": np.zeros((1, 2, h, w), np.float32), "id": np.ones((1, dim, h, w), np.float32)}
    return out


def test_decode_hand_computed_box_and_embedding() -> None:
    meta = ModelMeta(input_hw=(32, 64), classes=("pedestrian", "car"), reid_dim=4)
    out = _outputs()
    out["hm"][0, 1, 5, 10] = 0.9      # car peak at cell x=10, y=5
    out["hm"][0, 1, 5, 11] = 0.8      # its neighbour: suppressed by the 3x3 NMS
    out["hm"][0, 0, 1, 2] = 0.05      # below min_score
    out["wh"][0, :, 5, 10] = (4.0, 2.0)
    out["reg"][0, :, 5, 10] = (0.25, 0.5)
    out["id"][0, :, 5, 10] = (3.0, 0.0, 4.0, 0.0)
    lb = Letterbox(ratio=0.5, pad_x=0.0, pad_y=12.0)
    dets, reid = decode_heads(out, meta, lb, image_hw=(200, 300), min_score=0.1)
    assert len(dets) == 1
    # centre (10.25, 5.5) cells -> (41, 22) input px; half size (2, 1) cells -> (8, 4) px
    # input box (33, 18, 49, 26) -> image ((33-0)/0.5, (18-12)/0.5, ...) = (66, 12, 98, 28)
    np.testing.assert_allclose(dets.boxes_xyxy[0], [66, 12, 98, 28], atol=1e-4)
    assert dets.scores[0] == pytest.approx(0.9) and dets.classes[0] == 4  # VisDrone 'car'
    np.testing.assert_allclose(dets.embeddings[0], [0.6, 0, 0.8, 0], atol=1e-6)
    # the dense map is L2-normalised per cell and reg-aware in image px
    np.testing.assert_allclose(np.linalg.norm(reid.reid_map_dhw, axis=0), 1.0, atol=1e-5)
    np.testing.assert_allclose(reid.cells_to_image(np.array([5 * 16 + 10])), [[82.0, 20.0]], atol=1e-4)


def test_decode_ltrb_topk_and_no_clipping() -> None:
    meta = ModelMeta(input_hw=(32, 64), classes=("pedestrian", "car"), wh_format="ltrb", reid_dim=4)
    out = _outputs(wh_ch=4)
    for k, (y, x) in enumerate([(1, 1), (4, 4), (6, 12)]):
        out["hm"][0, 0, y, x] = 0.5 + 0.1 * k
        out["wh"][0, :, y, x] = (1.0, 2.0, 3.0, 4.0)
    lb = Letterbox(1.0, 0.0, 0.0)
    dets, _ = decode_heads(out, meta, lb, image_hw=(32, 64), min_score=0.1, top_k=2)
    assert len(dets) == 2
    np.testing.assert_allclose(dets.scores, [0.7, 0.6], atol=1e-6)  # best first
    # cell (12, 6): x1 = (12-1)*4 = 44, y1 = (6-2)*4 = 16, x2 = (12+3)*4 = 60, y2 = (6+4)*4 = 40:
    # past the 32-px image bottom, kept unclipped as FairMOT's post-processing does
    np.testing.assert_allclose(dets.boxes_xyxy[0], [44, 16, 60, 40], atol=1e-4)


def test_peak_nms_keeps_only_local_maxima() -> None:
    hm = np.zeros((1, 5, 5), np.float32)
    hm[0, 2, 2], hm[0, 2, 3], hm[0, 0, 0] = 0.9, 0.5, 0.3
    kept = peak_nms(hm)
    assert kept[0, 2, 2] == pytest.approx(0.9) and kept[0, 2, 3] == 0 and kept[0, 0, 0] == pytest.approx(0.3)


def test_model_meta_round_trip_and_errors() -> None:
    from amot_cli.errors import AmotError

    meta = ModelMeta(input_hw=(608, 1088), classes=("pedestrian", "car", "van", "truck", "bus"), source="x")
    props = meta.to_props()
    assert props["amot.input_size"] == "608x1088" and props["amot.classes"].startswith('["pedestrian"')
    back = ModelMeta.from_props(props)
    assert back.input_hw == (608, 1088) and back.classes == meta.classes and back.category_ids == [1, 4, 5, 6, 9]
    bad = dict(props, **{"amot.wh_format": "xyxy"})
    with pytest.raises(AmotError, match="wh_format"):
        ModelMeta.from_props(bad)
    with pytest.raises(AmotError, match="amot.stride"):
        ModelMeta.from_props({k: v for k, v in props.items() if k != "amot.stride"})
