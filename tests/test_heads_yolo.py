"""``amot.head = yolo``: ultralytics channels-first, YOLOX channels-last with objectness, and the
raw YOLOX grid, on ONNX graphs built here, against hand-computed decodes."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from head_models import base_props, make_head_model, uniform_frame

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.onnx_model import OnnxDetector, class_mask_for
from amot_cli.detect.preprocess import Letterbox
from amot_cli.errors import AmotError

pytest.importorskip("onnx")


def _ultralytics_rows() -> tuple[np.ndarray, np.ndarray]:
    """[1, 8, 6] (4 cxcywh + person, car, truck, kite) and the mask of entries = max(images)."""
    rows = np.zeros((6, 8), np.float32)
    rows[0, :4], rows[0, 5] = (20, 30, 16, 8), 0.9      # car
    rows[1, :4], rows[1, 5] = (21, 30, 16, 8), 0.8      # car, IoU 0.882 with row 0
    rows[2, :4], rows[2, 6] = (21, 30, 16, 8), 0.7      # truck, same box
    rows[3, :4], rows[3, 7] = (40, 20, 8, 8), 0.99      # kite: no VisDrone id
    rows[4, :4], rows[4, 4] = (50, 50, 8, 8), 0.05      # below min_score
    rows[5, :4] = (40, 40, 10, 20)                      # person = max(images)
    mask = np.zeros_like(rows)
    mask[5, 4] = 1.0
    return rows.T[None].copy(), mask.T[None].copy()


@pytest.fixture(scope="module")
def ultralytics_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out, mask = _ultralytics_rows()
    props = base_props((64, 64), ("person", "car", "truck", "kite"), "yolo", {})
    return make_head_model(tmp_path_factory.mktemp("yolo") / "v8.onnx",
                           {"output0": out, "extra": np.zeros((1, 3), np.float32)}, props, (64, 64),
                           masks={"output0": mask})


def test_yolo_channels_first_ultralytics(ultralytics_model: Path) -> None:
    det = OnnxDetector(ultralytics_model, threads=1)
    assert det.output_names == ["output0"] and not det.has_appearance   # the first output only
    # frame 128x256 -> ratio 0.25 -> 64x32, pad_y 16: image = (x / 0.25, (y - 16) / 0.25)
    dets, frame = det.detect(uniform_frame(128, 256, 204))
    # row 0: (12, 26, 28, 34) -> (48, 40, 112, 72); row 1 suppressed by row 0 (same class);
    # row 5 person 0.8: (35, 30, 45, 50) -> (140, 56, 180, 136), clipped to y2 = 128;
    # row 2 truck (13, 26, 29, 34) -> (52, 40, 116, 72) kept: another class; kite dropped
    np.testing.assert_allclose(dets.boxes_xyxy, [[48, 40, 112, 72], [140, 56, 180, 128], [52, 40, 116, 72]],
                               atol=1e-3)
    np.testing.assert_allclose(dets.scores, [0.9, 0.8, 0.7], atol=1e-6)
    assert dets.classes.tolist() == [4, 1, 6] and frame is None and dets.embeddings.shape == (3, 0)


def test_yolo_channels_last_objectness_xyxy_with_id(tmp_path: Path) -> None:
    rows = np.zeros((4, 7), np.float32)     # x1 y1 x2 y2, obj, pedestrian, car
    rows[0] = (4, 4, 20, 28, 0.5, 0.6, 0.9)   # obj * cls: (0.3, 0.45) -> car 0.45
    rows[1] = (30, 2, 50, 30, 1.0, 0.3, 0.0)  # pedestrian 0.3
    rows[2] = (4, 4, 20, 28, 0.1, 0.0, 0.9)   # car 0.09 < min_score although cls is 0.9
    rows[3] = (6, 4, 22, 28, 0.9, 0.0, 0.4)   # car 0.36, IoU 336/432 = 0.778 with row 0 -> suppressed
    ys, xs = np.mgrid[0:4, 0:8]
    id_map = np.stack([xs + 1, ys]).astype(np.float32)[None]   # (x + 1, y) at cell (x, y), stride 8
    props = base_props((32, 64), ("pedestrian", "car"), "yolo", {"objectness": "true", "box": "xyxy"},
                       {"amot.id_stride": "8"})
    det = OnnxDetector(make_head_model(tmp_path / "yolox.onnx", {"dets": rows[None], "id": id_map}, props,
                                       (32, 64)), threads=1)
    assert det.output_names == ["dets", "id"]
    dets, frame = det.detect(uniform_frame(32, 64, 10))
    np.testing.assert_allclose(dets.boxes_xyxy, [[4, 4, 20, 28], [30, 2, 50, 30]], atol=1e-4)
    np.testing.assert_allclose(dets.scores, [0.45, 0.3], atol=1e-6)
    assert dets.classes.tolist() == [4, 1]
    # centres (12, 16) -> cell (1, 2): (2, 2) / sqrt(8); (40, 16) -> cell (5, 2): (6, 2) / sqrt(40)
    np.testing.assert_allclose(dets.embeddings, [[1 / math.sqrt(2), 1 / math.sqrt(2)],
                                                 [6 / math.sqrt(40), 2 / math.sqrt(40)]], atol=1e-6)
    assert frame is not None and frame.stride == 8 and frame.map_hw == (4, 8)


def _grid_rows() -> np.ndarray:
    rows = np.zeros((20, 7), np.float32)   # strides 8, 16 over 32x32: 16 + 4 rows; car, bus
    rows[17] = (0.5, 0.25, math.log(2), 0.0, 0.8, 0.5, 0.0)   # level 1 cell (1, 0): car 0.4
    rows[14] = (0.0, 0.5, 0.0, math.log(0.5), 1.0, 0.0, 0.6)  # level 0 cell (2, 3): bus 0.6
    return rows[None]


def test_yolo_raw_grid_yolox(tmp_path: Path) -> None:
    props = base_props((32, 32), ("car", "bus"), "yolo", {
        "grid_strides": "[8, 16]", "objectness": "true", "layout": "channels_last"})
    det = OnnxDetector(make_head_model(tmp_path / "raw.onnx", {"output": _grid_rows()}, props, (32, 32)),
                       threads=1)
    dets, _ = det.detect(uniform_frame(32, 32, 0))
    # bus: cx = 2 * 8 = 16, cy = (0.5 + 3) * 8 = 28, w = e^0 * 8 = 8, h = 0.5 * 8 = 4 -> (12, 26, 20, 30)
    # car: cx = (0.5 + 1) * 16 = 24, cy = 0.25 * 16 = 4, w = 2 * 16, h = 16 -> (8, -4, 40, 12) -> clipped
    np.testing.assert_allclose(dets.boxes_xyxy, [[12, 26, 20, 30], [8, 0, 32, 12]], atol=1e-4)
    np.testing.assert_allclose(dets.scores, [0.6, 0.4], atol=1e-6)
    assert dets.classes.tolist() == [9, 4]
    short = base_props((32, 32), ("car", "bus"), "yolo", {"grid_strides": "[8]", "objectness": "true"})
    det = OnnxDetector(make_head_model(tmp_path / "short.onnx", {"output": _grid_rows()}, short, (32, 32)),
                       threads=1)
    with pytest.raises(AmotError, match=r"20 rows, but amot.yolo.grid_strides \[8\] over 32x32 give 16"):
        det.detect(uniform_frame(32, 32, 0))


def _meta(classes: tuple[str, ...], **other: str) -> ModelMeta:
    return ModelMeta.from_props(base_props((64, 64), classes, "yolo", {}, other))


def test_class_map_replaces_the_name_rules_and_drops_unmapped() -> None:
    from amot_cli.detect.heads import yolo

    out, _ = _ultralytics_rows()
    meta = _meta(("person", "car", "truck", "kite"), **{"amot.class_map": '{"person": 2, "car": 4}'})
    assert meta.category_ids == [2, 4, -1, -1]
    dets, _ = yolo.decode({"output0": out}, meta, Letterbox(1.0, 0.0, 0.0), (64, 64))
    assert dets.classes.tolist() == [4]      # truck and kite dropped; person row 5 is 0 here
    out[0, 4, 5] = 0.5
    dets, _ = yolo.decode({"output0": out}, meta, Letterbox(1.0, 0.0, 0.0), (64, 64))
    assert dets.classes.tolist() == [4, 2] and dets.scores.tolist() == pytest.approx([0.9, 0.5])


def test_classes_option_takes_visdrone_or_model_names() -> None:
    meta = _meta(("person", "car", "truck", "kite"))
    assert class_mask_for(meta, ["pedestrian"]).tolist() == [True, False, False, False]
    assert class_mask_for(meta, ["person", "truck"]).tolist() == [True, False, True, False]
    with pytest.raises(AmotError, match=r"van not in the model's classes \(pedestrian, car, truck; model "
                                        r"names: person, kite\)"):
        class_mask_for(meta, ["van"])


def test_yolo_layout_inference_and_shape_errors() -> None:
    from amot_cli.detect.heads.yolo import rows_nk

    a = np.arange(2 * 6, dtype=np.float32).reshape(1, 6, 2)
    assert rows_nk(a, 6, None, "o").shape == (2, 6)                   # channels first
    assert rows_nk(a.transpose(0, 2, 1), 6, None, "o").shape == (2, 6)  # channels last
    with pytest.raises(AmotError, match="set amot.yolo.layout"):
        rows_nk(np.zeros((1, 6, 6), np.float32), 6, None, "o")
    with pytest.raises(AmotError, match="expected 7 columns"):
        rows_nk(a, 7, None, "o")
    with pytest.raises(AmotError, match="expected 6 columns"):
        rows_nk(a, 6, "channels_last", "o")
