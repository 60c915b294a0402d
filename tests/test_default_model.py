"""The bundled default model: contract metadata, output shapes, and that it really detects."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.metrics.detection import APAccumulator
from amot_cli.synth import iter_sequence

MODELS = Path(__file__).resolve().parents[1] / "models"
FP32, INT8 = MODELS / "amot-synth-s.onnx", MODELS / "amot-synth-s-int8.onnx"
CONTRACT_KEYS = {"amot.contract", "amot.input_size", "amot.stride", "amot.classes", "amot.hm_sigmoid",
                 "amot.wh_format", "amot.channel_order", "amot.input_scale", "amot.input_mean",
                 "amot.input_std", "amot.pad_value", "amot.reid_dim", "amot.source"}


def test_files_exist_and_are_small() -> None:
    assert FP32.is_file() and INT8.is_file()
    assert FP32.stat().st_size + INT8.stat().st_size <= 20 * 2**20


@pytest.mark.parametrize("path", [FP32, INT8], ids=["fp32", "int8"])
def test_contract_metadata_and_shapes(path: Path) -> None:
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(path))
    props = {p.key: p.value for p in model.metadata_props}
    assert CONTRACT_KEYS <= set(props)
    assert props["amot.contract"] == "1" and props["amot.input_size"] == "416x736"
    assert json.loads(props["amot.classes"]) == ["pedestrian", "car", "van", "truck", "bus"]
    assert props["amot.hm_sigmoid"] == "true" and props["amot.wh_format"] == "wh"
    assert props["amot.reid_dim"] == "128" and props["amot.stride"] == "4"
    det = OnnxDetector(path, threads=2)
    x = np.random.default_rng(0).random((1, 3, 416, 736), dtype=np.float32)
    out = det.run(x)
    assert {k: v.shape for k, v in out.items()} == {
        "hm": (1, 5, 104, 184), "wh": (1, 2, 104, 184), "reg": (1, 2, 104, 184), "id": (1, 128, 104, 184)}
    assert 0.0 <= out["hm"].min() and out["hm"].max() <= 1.0  # sigmoid inside the graph
    out2 = det.run(np.zeros((1, 3, 256, 448), np.float32))  # dynamic input size
    assert out2["hm"].shape == (1, 5, 64, 112)


@pytest.fixture(scope="module")
def held_out_frames():
    return list(iter_sequence("uav", seed=4242, num_frames=24, jpeg=True))[::3]


def _accumulate(path: Path, frames) -> APAccumulator:
    det = OnnxDetector(path, threads=2, min_score=0.05)
    acc = APAccumulator()
    for f in frames:
        d, _ = det.detect(f.image_bgr)
        gt = f.boxes_xywh
        acc.add(d.boxes_xyxy, d.scores, d.classes, np.c_[gt[:, :2], gt[:, :2] + gt[:, 2:]], f.classes,
                f.visibility < 0.25)
    return acc


@pytest.fixture(scope="module")
def matched(held_out_frames) -> dict[str, APAccumulator]:
    return {"fp32": _accumulate(FP32, held_out_frames), "int8": _accumulate(INT8, held_out_frames)}


def test_detects_cars_and_pedestrians_on_unseen_scenes(matched) -> None:
    fp32, int8 = matched["fp32"].result(), matched["int8"].result()
    assert fp32[4] >= 0.8 and fp32[1] >= 0.5  # car, pedestrian (8 frames: a sanity bound, not the benchmark)
    assert int8[4] >= fp32[4] - 0.05


def test_int8_boxes_are_as_tight_as_fp32(matched) -> None:
    """The box size and offset heads stay float in the int8 file (export.quantize.FP32_HEADS):
    the mean IoU of its hits above the tracker's 0.4 is the fp32 file's within 0.015 for
    pedestrians and cars. With those heads int8 it was 0.024 and 0.029 lower on these frames.
    With them float, stage 13's cars are 0.011 lower on these frames; on 20 frames each of
    `uav` 4242, `uav` 5151 and `hard` 4343, pedestrians -0.002 to -0.001 and cars -0.011 to
    +0.005 (stage 12: -0.002 to -0.001 and -0.004 to +0.008): the quantised backbone's share,
    which moves with the weights."""
    for cls in (1, 4):
        assert matched["int8"].mean_iou_above(cls, 0.4) >= matched["fp32"].mean_iou_above(cls, 0.4) - 0.015
