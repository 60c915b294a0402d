"""``amot.head = gfl``: split and packed NanoDet/GFL layouts on ONNX graphs built here, against
hand-computed decodes (priors, distribution expectation, letterbox, NMS, class map, ``id``)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from head_models import NEG, base_props, bins, make_head_model, uniform_frame

from amot_cli.detect.onnx_model import OnnxDetector

pytest.importorskip("onnx")

INPUT_HW = (48, 80)          # strides 16, 32 -> 3x5 + 2x3 = 21 priors (ceil(48/32) = 2)
CLASSES = ("person", "car", "dog")   # COCO names: person -> 1, car -> 4, dog -> dropped
N, BINS = 21, 4              # reg_max 3
# frame 120x160 -> ratio min(48/120, 80/160) = 0.4 -> 48x64, pad_x 8: image = ((x - 8) / 0.4, y / 0.4)
FRAME_HW, GREY = (120, 160), 204   # max(images) = 204/255 = 0.8 (the padding is 128)

# prior index: level 0 (stride 16, 5 columns) y*5 + x; level 1 (stride 32, 3 columns) 15 + y*3 + x
A, B, C, D, E = 7, 16, 2, 12, 20


def _design(logit_scores: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cls [1, N, 3], reg [1, N, 16], mask of cls entries that add max(images))."""
    cls = np.zeros((1, N, 3), np.float32)
    reg = np.zeros((1, N, 4 * BINS), np.float32)
    cls[0, A, 1], cls[0, B, 1], cls[0, C, 0] = 0.9, 0.8, 0.7      # car, car, person
    cls[0, D, 2], cls[0, D, 0] = 0.95, 0.05                        # dog (dropped), person too low
    sides = {A: (1.5, 1, 2, 0.75), B: (0.75, 0, 1, 0.75), C: (1.5, 0, 2, 1.5), E: (0.5, 0.5, 0.5, 0.5)}
    for prior, expect in sides.items():
        reg[0, prior] = np.concatenate([bins(v, BINS) for v in expect])
    mask = np.zeros_like(cls)
    mask[0, E, 0] = 1.0                                            # person = max(images)
    if logit_scores:
        pos = cls > 0
        logit = np.full_like(cls, NEG)
        logit[pos] = np.log(cls[pos] / (1 - cls[pos]))
        cls = logit
        cls[0, E, 0] = 0.0                                         # sigmoid(0 + 0.8)
    return cls, reg, mask


def _id_map() -> np.ndarray:
    """[1, 3, 6, 10] at stride 8: the vector at cell (x, y) is (1, x, y)."""
    ys, xs = np.mgrid[0:6, 0:10]
    return np.stack([np.ones_like(xs), xs, ys]).astype(np.float32)[None]


@pytest.fixture(scope="module")
def split_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cls, reg, mask = _design(logit_scores=False)
    props = base_props(INPUT_HW, CLASSES, "gfl", {"strides": "[16, 32]", "reg_max": "3", "layout": "split"},
                       {"amot.id_stride": "8", "amot.reid_dim": "3"})
    aux = np.zeros((1, 5), np.float32)  # an output no family reads: never asked for
    return make_head_model(tmp_path_factory.mktemp("gfl") / "split.onnx",
                           {"aux": aux, "cls": cls, "reg": reg, "id": _id_map()}, props, INPUT_HW,
                           masks={"cls": mask})


@pytest.fixture(scope="module")
def packed_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cls, reg, mask = _design(logit_scores=True)
    props = base_props(INPUT_HW, CLASSES, "gfl", {
        "strides": "[16,32]", "reg_max": "3", "layout": "packed", "score_sigmoid": "false",
        "center_offset": "0.5", "nms_iou": "0.45"})
    packed = np.concatenate([cls, reg], axis=2)
    return make_head_model(tmp_path_factory.mktemp("gfl") / "packed.onnx", {"output": packed}, props,
                           INPUT_HW, masks={"output": np.concatenate([mask, np.zeros_like(reg)], axis=2)})


def test_gfl_split_hand_computed(split_model: Path) -> None:
    det = OnnxDetector(split_model, threads=1)
    assert det.meta.head == "gfl" and det.output_names == ["cls", "reg", "id"] and det.has_appearance
    dets, frame = det.detect(uniform_frame(*FRAME_HW, GREY))
    # A: prior (2, 1) stride 16, centre (32, 16); l t r b = (1.5, 1, 2, 0.75) bins x 16 = 24 16 32 12
    #    -> input (8, 0, 64, 28) -> image (0, 0, 140, 70)
    # B: car (8, 0, 64, 24) IoU 0.857 with A > 0.6 -> suppressed
    # E: prior (2, 1) stride 32, centre (64, 32), all sides 0.5 x 32 = 16 -> (48, 16, 80, 48)
    #    -> image (100, 40, 180, 120), clipped to x2 = 160; score = max(images) = 0.8
    # C: person (8, 0, 64, 24) -> (0, 0, 140, 60): same box as B but another class -> kept
    # D: dog -> dropped (no VisDrone id); its person score 0.05 < min_score
    np.testing.assert_allclose(dets.boxes_xyxy, [[0, 0, 140, 70], [100, 40, 160, 120], [0, 0, 140, 60]],
                               atol=1e-3)
    np.testing.assert_allclose(dets.scores, [0.9, 0.8, 0.7], atol=1e-6)
    assert dets.classes.tolist() == [4, 1, 1]
    # embeddings at the box centres in input px // 8: A (36, 14) -> cell (4, 1); E (64, 32) -> (8, 4)
    np.testing.assert_allclose(dets.embeddings, [np.array([1, 4, 1]) / math.sqrt(18), np.array([1, 8, 4]) / 9,
                                                 np.array([1, 4, 1]) / math.sqrt(18)], atol=1e-6)
    assert frame is not None and frame.map_hw == (6, 10) and frame.stride == 8
    np.testing.assert_allclose(frame.reg_2hw, 0.5)
    # cell (4, 1) centre: ((4.5 * 8 - 8) / 0.4, (1.5 * 8 - 0) / 0.4)
    np.testing.assert_allclose(frame.cells_to_image(np.array([1 * 10 + 4])), [[70, 30]], atol=1e-4)


def test_gfl_packed_logits_offset_and_nms_iou(packed_model: Path) -> None:
    det = OnnxDetector(packed_model, threads=1)
    assert det.output_names == ["output"] and not det.has_appearance
    out = det.run(det.preprocess(uniform_frame(*FRAME_HW, GREY))[0])
    from amot_cli.detect.preprocess import Letterbox

    lb = Letterbox(0.4, 8.0, 0.0)
    dets, frame = det.decode(out, lb, FRAME_HW)
    # centres move by half a stride: A (40, 24) -> (16, 8, 72, 36) -> image (20, 20, 160, 90)
    # B (48, 16) -> (24, 16, 80, 40): IoU with A = 960 / 1952 = 0.492 > 0.45 -> suppressed
    # C (40, 8) -> (16, 8, 72, 32) -> (20, 20, 160, 80); E (80, 48) -> (64, 32, 96, 64) -> (140, 80, 160, 120)
    np.testing.assert_allclose(dets.boxes_xyxy, [[20, 20, 160, 90], [20, 20, 160, 80], [140, 80, 160, 120]],
                               atol=1e-3)
    np.testing.assert_allclose(dets.scores, [0.9, 0.7, 1 / (1 + math.exp(-0.8))], atol=1e-5)
    assert dets.classes.tolist() == [4, 1, 1] and frame is None and dets.embeddings.shape == (3, 0)
    # the same outputs with the default IoU 0.6 keep B: (24, 16, 80, 40) -> (40, 40, 160, 100)
    loose = dataclasses.replace(det._meta_run, head_params=dataclasses.replace(det.meta.head_params, nms_iou=0.6))
    from amot_cli.detect.heads import gfl

    dets6, _ = gfl.decode(out, loose, lb, FRAME_HW)
    assert len(dets6) == 4
    np.testing.assert_allclose(dets6.boxes_xyxy[1], [40, 40, 160, 100], atol=1e-3)


def test_gfl_distribution_expectation() -> None:
    from amot_cli.detect.heads.gfl import distances_px

    logits = np.log(np.array([[[0.1, 0.2, 0.3, 0.4]] * 4], np.float32))      # E = 0.2 + 0.6 + 1.2 = 2
    np.testing.assert_allclose(distances_px(logits, np.array([8.0])), [[16, 16, 16, 16]], atol=1e-5)


def test_gfl_wrong_prior_count_is_one_line_error(split_model: Path, tmp_path: Path) -> None:
    from amot_cli.errors import AmotError

    cls, reg, _ = _design(logit_scores=False)
    props = base_props(INPUT_HW, CLASSES, "gfl", {"strides": "[8, 16, 32]", "reg_max": "3", "layout": "split"})
    det = OnnxDetector(make_head_model(tmp_path / "m.onnx", {"cls": cls, "reg": reg}, props, INPUT_HW), threads=1)
    with pytest.raises(AmotError, match=r"'cls' has shape \[21, 3\].*expected \[81, 3\]"):
        det.detect(uniform_frame(*FRAME_HW, GREY))
    with pytest.raises(AmotError, match="lacks the output.*output"):
        OnnxDetector(make_head_model(tmp_path / "p.onnx", {"cls": cls}, dict(props, **{"amot.gfl.layout": "packed"}),
                                     INPUT_HW), threads=1)
