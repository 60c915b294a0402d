"""``export.calibrate_hm``: per-class ``hm`` logit offsets that put each class's F1-best operating
point at the tracker's threshold, and their application to a contract ONNX file."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")

from amot_cli.metrics.detection import APAccumulator  # noqa: E402
from export.calibrate_hm import apply_offsets, best_offset, fit_offsets, hm_bias_index  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "models" / "amot-synth-s-int8.onnx"


def _accumulator() -> APAccumulator:
    """Class 4: three objects; detections 0.9 (hit), 0.35 (hit), 0.3 (hit), 0.2 (background)."""
    acc = APAccumulator()
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], float)
    det = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10], [60, 0, 70, 10]], float)
    acc.add(det, np.array([0.9, 0.35, 0.3, 0.2]), np.array([4, 4, 4, 4]), gt, np.array([4, 4, 4]),
            np.zeros(3, bool))
    return acc


def test_counts_above_and_the_best_offset_by_hand() -> None:
    acc = _accumulator()
    assert acc.counts_above(4, 0.4) == (1, 0, 3)
    assert acc.counts_above(4, 0.25) == (3, 0, 3)
    assert acc.counts_above(4, 0.1) == (3, 1, 3)
    # at 0.4: F1 = 2*1 / (3 + 1) = 0.5. All three hits and not the background need a kept-score
    # threshold in [0.2, 0.3): sigmoid(logit(0.4) - delta) < 0.3 <=> delta > logit(0.4) - logit(0.3)
    # = 0.442, and >= 0.2 <=> delta <= 0.981; the smallest grid value is 0.45
    assert math.log(0.4 / 0.6) - math.log(0.3 / 0.7) == pytest.approx(0.442, abs=1e-3)
    delta, f1, f1_0 = best_offset(acc, 4, 0.4)
    assert (delta, f1, f1_0) == (pytest.approx(0.45), pytest.approx(1.0), pytest.approx(0.5))
    # a class whose threshold is already best keeps offset 0 (ties go to the smallest |delta|)
    acc2 = APAccumulator()
    acc2.add(np.array([[0, 0, 10, 10]], float), np.array([0.9]), np.array([1]),
             np.array([[0, 0, 10, 10]], float), np.array([1]), np.zeros(1, bool))
    assert best_offset(acc2, 1, 0.4) == (0.0, pytest.approx(1.0), pytest.approx(1.0))


def test_offsets_shift_each_class_logit_by_its_delta_and_are_recorded(tmp_path) -> None:
    """On the bundled int8 model: the written file's hm logits differ from the original's by the
    class's offset at every cell (the sigmoid is inside the graph), and amot.source says so."""
    ort = pytest.importorskip("onnxruntime")
    from amot_cli.detect.onnx_model import OnnxDetector
    from amot_cli.synth import render_frames

    offsets = {1: 0.3, 2: -0.25}
    out = tmp_path / "cal.onnx"
    apply_offsets(MODEL, out, offsets, ("pedestrian", "car", "van", "truck", "bus"), "test offsets")
    det = OnnxDetector(MODEL, threads=1)
    tensor, _ = det.preprocess(render_frames("uav", seed=11, num_frames=1)[0])
    hm0 = ort.InferenceSession(str(MODEL)).run(["hm"], {"images": tensor})[0].astype(np.float64)
    hm1 = ort.InferenceSession(str(out)).run(["hm"], {"images": tensor})[0].astype(np.float64)
    ok = (hm0 > 1e-3) & (hm0 < 1 - 1e-3) & (hm1 > 1e-3) & (hm1 < 1 - 1e-3)
    with np.errstate(divide="ignore"):  # saturated cells, masked by ok
        shift = np.where(ok, np.log(hm1 / (1 - hm1)) - np.log(hm0 / (1 - hm0)), np.nan)
    for c in range(hm0.shape[1]):
        assert np.nanmax(np.abs(shift[0, c] - offsets.get(c, 0.0))) < 1e-3
    source = {p.key: p.value for p in onnx.load(str(out), load_external_data=False).metadata_props}["amot.source"]
    assert source.endswith("; test offsets") and source.startswith("amot-synth-s")


def test_fit_offsets_on_a_few_frames_and_a_model_without_hm_bias(tmp_path) -> None:
    pytest.importorskip("onnxruntime")
    from benchmarks.detection_ap import load_frames

    frames = list(load_frames("uav", 500, 1, 4))
    offsets, lines = fit_offsets(MODEL, frames, 0.4, threads=1)
    assert set(offsets) <= set(range(5)) and all(-1.5 <= d <= 1.5 for d in offsets.values())
    assert len(lines) == 5 and lines[0].startswith("pedestrian: ")
    empty = onnx.helper.make_model(onnx.helper.make_graph([], "g", [], []))
    with pytest.raises(SystemExit, match="not a JDE contract model"):
        hm_bias_index(empty)


def test_calibrate_writes_the_same_offsets_into_every_export_of_the_net(tmp_path) -> None:
    """``calibrate`` (what ``export.make_default --calibrate-hm`` runs) fits once, on the first file,
    and writes the fp32 twin with the identical bias change and note; a missing file is one error."""
    pytest.importorskip("onnxruntime")
    from numpy.testing import assert_allclose
    from onnx import numpy_helper

    from export.calibrate_hm import HM_BIAS, calibrate

    fp32 = MODEL.with_name("amot-synth-s.onnx")
    lines = calibrate(MODEL, [fp32], tmp_path, presets=("uav",), num_seqs=1, frames=3, threads=1)
    assert lines[-2:] == [f"wrote {tmp_path / MODEL.name}", f"wrote {tmp_path / fp32.name}"]

    def bias_and_source(path: Path):
        m = onnx.load(str(path))
        bias = next(numpy_helper.to_array(i) for i in m.graph.initializer if i.name == HM_BIAS)
        return bias.astype(np.float64), {p.key: p.value for p in m.metadata_props}["amot.source"]

    changes, notes = [], []
    for path in (MODEL, fp32):
        (b0, _), (b1, src) = bias_and_source(path), bias_and_source(tmp_path / path.name)
        changes.append(b1 - b0)
        notes.append(src.rsplit("; hm logit offsets", 1)[1])
    assert_allclose(changes[0], changes[1], atol=1e-6)
    assert notes[0] == notes[1] and "seed 500, 1 x 3 frames each" in notes[0]
    with pytest.raises(SystemExit, match="no such file"):
        calibrate(tmp_path / "missing.onnx")
