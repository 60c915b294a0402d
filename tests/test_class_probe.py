"""``export.class_probe``: the head's class decision, the linear probes and their scores, by hand,
and one end-to-end pass over the bundled fp32 model."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")

from export.class_probe import (VEHICLE_NAMES, collect, fit_probe, head_decision,  # noqa: E402
                                load_model, scores)

MODELS = Path(__file__).resolve().parents[1] / "models"
CLASSES = ["pedestrian", "car", "van", "truck", "bus"]


def test_head_decision_is_the_highest_vehicle_logit_over_the_3x3_cells() -> None:
    logits = np.full((2, 9, 5), -5.0, np.float32)
    logits[0, 4, 1] = 1.0           # sample 0: car 1.0 at the centre ...
    logits[0, 8, 2] = 1.5           # ... but van 1.5 in a corner cell: van
    logits[0, 0, 0] = 9.0           # a pedestrian logit never counts
    logits[1, 2, 4] = 0.5           # sample 1: bus
    logits[1, 4, 3] = 0.4           # truck a little lower
    assert head_decision(logits.reshape(2, -1), CLASSES).tolist() == [VEHICLE_NAMES.index("van"), VEHICLE_NAMES.index("bus")]


def test_scores_by_hand() -> None:
    y = np.array([0, 0, 0, 1, 1, 2])        # car x3, van x2, truck
    pred = np.array([0, 1, 0, 0, 1, 2])     # one car called van, one van called car
    s = scores(pred, y, np.array([10.0, 20, 40, 20, 30, 50]))
    assert s["samples"] == 6 and s["accuracy"] == pytest.approx(4 / 6, abs=1e-4)
    assert s["recall"] == {"car": pytest.approx(2 / 3, abs=1e-4), "van": 0.5, "truck": 1.0}  # no bus: not scored
    assert s["balanced_accuracy"] == pytest.approx((2 / 3 + 0.5 + 1.0) / 3, abs=1e-4)
    assert s["confusion"]["car"] == {"car": 2, "van": 1, "truck": 0, "bus": 0}
    assert s["confusion"]["van"]["car"] == 1 and "bus" not in s["confusion"]
    # by size (edges 16, 24, 32 px): the car called van is the 20-px one
    assert s["recall_by_size"]["car"] == {"< 16 px": [1, 1.0], "16-24 px": [1, 0.0], ">= 32 px": [1, 1.0]}
    assert s["recall_by_size"]["van"] == {"16-24 px": [1, 0.0], "24-32 px": [1, 1.0]}


def test_fit_probe_separates_what_is_linearly_separable_and_not_noise() -> None:
    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 800)
    centres = np.array([[3, 0], [0, 3], [-3, 0], [0, -3]], np.float32)
    x = (centres[y] + rng.normal(0, 0.5, (800, 2))).astype(np.float32)
    x = np.c_[x, rng.normal(0, 1, (800, 6)).astype(np.float32)]  # six useless features
    predict = fit_probe(x[:400], y[:400], l2=1e-3)
    assert (predict(x[400:]) == y[400:]).mean() > 0.99
    # labels unrelated to the features: held-out accuracy stays near chance (0.25)
    y_noise = rng.integers(0, 4, 800)
    predict = fit_probe(x[:400], y_noise[:400], l2=1e-3)
    assert (predict(x[400:]) == y_noise[400:]).mean() < 0.4


def test_collect_on_the_bundled_model_matches_its_onnx_logits() -> None:
    """The torch copy reproduces the ONNX ``hm`` scores, and every sample is a vehicle of the scene."""
    from amot_cli.detect.onnx_model import OnnxDetector
    from benchmarks.detection_ap import load_frames

    path = MODELS / "amot-synth-s.onnx"
    model, det = load_model(path), OnnxDetector(path, threads=2)
    s = collect(model, det, [("uav", 1000, 1, 2)], threads=2)
    # the same vehicles counted here by the rules alone (uav has no ignored regions); the
    # letterbox maps 1280x720 onto 672x378 + 3 px of padding top and bottom
    expected = []
    for _, f, min_vis, _ in load_frames("uav", 1000, 1, 2):
        centre_cell = ((f.boxes_xywh[:, :2] + f.boxes_xywh[:, 2:] / 2) * 672 / 1280 + (0, 3)) // 4
        ok = (f.visibility >= min_vis) & np.isin(f.classes, [4, 5, 6, 9]) & (centre_cell[:, 0] >= 1) & \
            (centre_cell[:, 0] < 167) & (centre_cell[:, 1] >= 1) & (centre_cell[:, 1] < 95)
        expected += [VEHICLE_NAMES.index({4: "car", 5: "van", 6: "truck", 9: "bus"}[c]) for c in f.classes[ok]]
    assert len(expected) >= 10 and s.labels.tolist() == expected
    assert s.head_logits.shape == (len(s.labels), 45) and s.trunk.shape == (len(s.labels), 9, 64)
    image, *_ = next(iter(load_frames("uav", 1000, 1, 1)))
    tensor, _ = det.preprocess(image)
    import torch
    with torch.no_grad():
        hm_torch = torch.sigmoid(model(torch.from_numpy(tensor))["hm"]).numpy()
    hm_onnx = det.run(tensor)["hm"]  # the contract's scores: sigmoid in the graph (amot.hm_sigmoid)
    assert np.abs(hm_torch - hm_onnx).max() < 1e-4


def test_a_model_that_is_not_jde_small_gets_a_one_line_error() -> None:
    with pytest.raises(SystemExit, match="no JDESmall architecture"):
        load_model(MODELS / "amot-coco-nanodet-int8.onnx")
    with pytest.raises(SystemExit, match="give its fp32 export"):
        load_model(MODELS / "amot-synth-s-int8.onnx")


def test_crops_are_centred_on_the_cell_and_padded_outside() -> None:
    from export.crop_cnn import CROP_PX, crops

    tensor = np.zeros((1, 3, 128, 160), np.float32)
    tensor[0, :, 42, 26] = 1.0                     # the centre pixel of cell (6, 10): x 6*4+2, y 10*4+2
    samples = np.array([[1, 6, 10, 20.0], [0, 0, 0, 5.0]])
    out = crops(tensor, samples)
    assert out.shape == (2, 3, CROP_PX, CROP_PX)
    r = CROP_PX // 2
    assert out[0, :, r, r].tolist() == [1.0, 1.0, 1.0] and out[0].sum() == 3.0
    # cell (0, 0): its centre is input px (2, 2), so the window's first r - 2 rows and columns lie outside
    assert (out[1, :, :r - 2, :] == 0.5).all() and (out[1, :, :, :r - 2] == 0.5).all()
    assert (out[1, :, r - 2:, r - 2:] == 0.0).all()


def test_training_crops_are_labelled_vehicles_of_fresh_scenes() -> None:
    from itertools import islice

    from export.crop_cnn import CROP_PX, _TrainingCrops, build_cnn

    pairs = list(islice(iter(_TrainingCrops(MODELS / "amot-synth-s-int8.onnx", seed=0)), 60))
    labels = {label for _, label in pairs}
    assert labels <= set(range(len(VEHICLE_NAMES))) and len(labels) >= 2
    assert all(c.shape == (3, CROP_PX, CROP_PX) for c, _ in pairs)
    import torch
    assert build_cnn()(torch.stack([c for c, _ in pairs[:4]])).shape == (4, len(VEHICLE_NAMES))


def test_head_shares_normalise_the_vehicle_scores_over_the_3x3_cells() -> None:
    from export.crop_cnn import head_shares

    s = np.zeros((1, 9, 5), np.float32)
    s[0, 4, 1], s[0, 0, 1] = 0.2, 0.6    # car: its best cell is 0.6
    s[0, 3, 2] = 0.3                     # van 0.3
    s[0, 5, 0] = 0.9                     # pedestrian: left out
    shares = head_shares(s.reshape(1, -1), CLASSES)
    # truck and bus score 0 -> floored at 1e-6 each; car 0.6 and van 0.3 of the sum 0.9 + 2e-6
    assert shares[0].tolist() == pytest.approx([0.6 / 0.900002, 0.3 / 0.900002, 1e-6 / 0.900002, 1e-6 / 0.900002])
    assert shares.sum() == pytest.approx(1.0)


def test_cells_3x3_are_the_neighbourhood_row_by_row() -> None:
    from export.class_probe import cells_3x3

    m = np.arange(2 * 4 * 5, dtype=np.float32).reshape(2, 4, 5)   # value = c * 20 + y * 5 + x
    out = cells_3x3(m, np.array([[1, 1], [3, 2]]))
    assert out.shape == (2, 9, 2)
    assert out[0, :, 0].tolist() == [0, 1, 2, 5, 6, 7, 10, 11, 12]   # around (x 1, y 1), channel 0
    assert out[1, 4].tolist() == [13, 33]                             # centre (x 3, y 2), both channels
