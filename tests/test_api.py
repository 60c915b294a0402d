"""The Python API from the package root: README examples, input checks, owned arrays."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amot_cli import AmotError, Detections, ReidFrame, Tracker, TrackerConfig

REPO = Path(__file__).resolve().parents[1]


def _readme_examples() -> list[str]:
    """The ```python blocks of the README's "Python API" section."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_readme_has_the_two_examples() -> None:
    blocks = _readme_examples()
    assert len(blocks) == 2 and "Detections(" in blocks[0] and 'Detector("synth")' in blocks[1]


def test_readme_example_own_detections(capsys) -> None:
    ns: dict = {}
    exec(compile(_readme_examples()[0], "README.md", "exec"), ns)
    tracks = ns["tracks"]
    # frame 1 starts both tracks (confirmed on a tracker's first frame; classes in id order,
    # pedestrian 1 then car 4); IoU keeps the IDs
    assert tracks.ids.tolist() == [1, 2] and tracks.classes.tolist() == [1, 4]
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 10 and all(line.split()[1] in ("1", "2") for line in lines)
    # the car moved 4 px per frame: the last Kalman box is close to the last detection
    np.testing.assert_allclose(tracks.boxes_xyxy[1], [120, 50, 160, 80], atol=1.5)
    np.testing.assert_allclose(tracks.boxes_xyxy[0], [300, 200, 312, 230], atol=1e-6)


def test_readme_example_detector_on_frames(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    ns: dict = {}
    exec(compile(_readme_examples()[1], "README.md", "exec"), ns)
    dets, reid, tracks = ns["dets"], ns["reid"], ns["tracks"]
    assert len(dets) > 5 and dets.embeddings.shape == (len(dets), 128)
    assert reid.reid_map_dhw.shape[0] == 128 and len(tracks) > 5
    assert len(set(tracks.ids.tolist())) == len(tracks)


# ----------------------------------------------------------------------------- Detections

def _dets(**kw) -> dict:
    base = {"boxes_xyxy": [[0, 0, 10, 10], [5, 5, 20, 30]], "scores": [0.9, 0.5],
            "classes": [4, 1], "embeddings": [[1.0, 0.0], [0.0, 1.0]]}
    base.update(kw)
    return base


@pytest.mark.parametrize("change, field", [
    ({"boxes_xyxy": [[0, 0, 10], [5, 5, 20]]}, "boxes_xyxy: expected shape (N, 4)"),
    ({"boxes_xyxy": [[0, 0, 10, np.nan], [5, 5, 20, 30]]}, "boxes_xyxy: row 0 is not finite"),
    ({"boxes_xyxy": [[0, 0, 10, 10], [5, 5, np.inf, 30]]}, "boxes_xyxy: row 1 is not finite"),
    ({"boxes_xyxy": [[10, 0, 0, 10], [5, 5, 20, 30]]}, "boxes_xyxy: row 0"),
    ({"scores": [0.9]}, "scores: 1 rows, but boxes_xyxy has 2"),
    ({"scores": [0.9, 1.5]}, "scores: row 1 is 1.5"),
    ({"scores": [[0.9, 0.5]]}, "scores: expected shape (N,)"),
    ({"classes": [4.5, 1]}, "classes: class ids must be integers"),
    ({"classes": [4, 1, 1]}, "classes: 3 rows"),
    ({"embeddings": [[1.0, 0.0]]}, "embeddings: 1 rows"),
    ({"embeddings": [[1.0, np.nan], [0.0, 1.0]]}, "embeddings: row 0 is not finite"),
    ({"scores": ["a", "b"]}, "scores: not a numeric array"),
])
def test_detections_reject_bad_fields(change: dict, field: str) -> None:
    with pytest.raises(ValueError, match=re.escape("Detections." + field)):
        Detections(**_dets(**change))


def test_detections_renormalise_copy_and_default() -> None:
    emb = np.array([[3.0, 4.0], [0.0, 0.0]], np.float32)
    boxes = np.array([[0, 0, 10, 10], [5, 5, 20, 30]], np.float32)
    d = Detections(boxes, np.array([0.9, 0.5]), np.array([4, 1]), emb)
    np.testing.assert_allclose(d.embeddings, [[0.6, 0.8], [0.0, 0.0]])   # 3-4-5; zero stays
    emb[:] = 7.0
    boxes[:] = 0.0                             # the caller reuses its buffers
    np.testing.assert_allclose(d.embeddings[0], [0.6, 0.8])
    assert d.boxes_xyxy[1].tolist() == [5, 5, 20, 30]
    assert d.boxes_xyxy.dtype == np.float32 and d.classes.dtype == np.int32
    plain = Detections([[0, 0, 4, 4]], [0.7])
    assert plain.classes.tolist() == [-1] and plain.embeddings.shape == (1, 0)
    assert len(Detections([], [])) == 0


# ----------------------------------------------------------------------------- ReidFrame

def test_reid_frame_checks_copies_and_normalises() -> None:
    emap = np.zeros((3, 6), np.float32)
    emap[0] = 2.0
    emap[:, 4] = [0, 3, 4]
    reg = np.zeros((2, 6), np.float32)
    f = ReidFrame(emap, reg, (2, 3))
    np.testing.assert_allclose(f.reid_map_dhw[:, 4], [0, 0.6, 0.8])
    np.testing.assert_allclose(f.reid_map_dhw[:, 0], [1, 0, 0])
    emap[:] = 0.0
    assert f.reid_map_dhw[0, 0] == 1.0                      # a copy
    with pytest.raises(ValueError, match=r"ReidFrame.reid_map_dhw: expected shape \(D, 2\*3=6\)"):
        ReidFrame(np.zeros((3, 5), np.float32), reg, (2, 3))
    with pytest.raises(ValueError, match="ReidFrame.reg_2hw"):
        ReidFrame(emap, np.zeros((2, 5), np.float32), (2, 3))
    bad = np.ones((3, 6), np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="cell 2 contains NaN"):
        ReidFrame(bad, reg, (2, 3))
    with pytest.raises(ValueError, match="ReidFrame.stride"):
        ReidFrame(np.ones((3, 6), np.float32), reg, (2, 3), stride=0)


# ----------------------------------------------------------------------------- Tracker

def _frame_pair(dim: int = 4) -> tuple[Detections, ReidFrame]:
    rng = np.random.default_rng(0)
    emb = rng.standard_normal((2, dim)).astype(np.float32)
    d = Detections([[0, 0, 8, 8], [20, 20, 28, 28]], [0.9, 0.9], [4, 4], emb)
    emap = rng.standard_normal((dim, 64)).astype(np.float32)
    return d, ReidFrame(emap, np.zeros((2, 64), np.float32), (8, 8))


def test_tracker_update_checks_inputs() -> None:
    d, reid = _frame_pair()
    tracker = Tracker()
    with pytest.raises(ValueError, match="detections.embeddings: D=4, but the ReID map has D=6"):
        tracker.update(d, _frame_pair(6)[1])
    with pytest.raises(ValueError, match="detections: expected amot_cli.Detections"):
        tracker.update(np.zeros((2, 4)))          # type: ignore[arg-type]
    with pytest.raises(ValueError, match="image_hw"):
        tracker.update(d, reid, image_hw=(0, 10))
    tracker.update(d, reid)
    with pytest.raises(ValueError, match="this tracker's tracks have D=4"):
        tracker.update(Detections([[0, 0, 8, 8]], [0.9], [4], np.ones((1, 3))))
    assert len(tracker.update(Detections([], []))) == 0     # an empty frame of any D is fine
    with pytest.raises(ValueError, match="config: expected a TrackerConfig"):
        Tracker({"sigma": 5})                                # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sigma"):
        TrackerConfig(sigma=-1.0)


def test_buffers_reused_in_place_give_the_same_tracks() -> None:
    """A Python user who refills one map buffer (and one detections buffer) per frame must get
    exactly the tracks of fresh arrays: nothing is keyed on an array's identity."""
    from tracking_scenes import SceneOptions, build_scene, linear_gt

    starts = [(40.0 + 60 * i, 40.0 + 50 * (i % 3)) for i in range(9)]
    scene = build_scene(linear_gt(starts, [(1.5, 0.5)] * 9, 20), SceneOptions(dim=32))
    fresh = Tracker()
    reused = Tracker()
    buf_map = np.empty_like(scene[0].reid.reid_map_dhw)
    for s in scene:
        want = fresh.update(s.dets, ReidFrame(s.reid.reid_map_dhw.copy(), s.reid.reg_2hw,
                                              s.reid.map_hw), (384, 640))
        buf_map[:] = s.reid.reid_map_dhw
        got = reused.update(s.dets, ReidFrame(buf_map, s.reid.reg_2hw, s.reid.map_hw), (384, 640))
        np.testing.assert_array_equal(got.ids, want.ids)
        np.testing.assert_array_equal(got.boxes_xyxy, want.boxes_xyxy)
    assert len(want) == 9


# ----------------------------------------------------------------------------- Detector

def test_detector_names_frames_and_errors(tmp_path: Path) -> None:
    from amot_cli import Detector, resolve_model

    assert resolve_model("synth").name == "amot-synth-s-int8.onnx"
    assert resolve_model(None) == resolve_model("coco")
    assert resolve_model("coco").name == "amot-coco-nanodet-int8.onnx"
    with pytest.raises(AmotError, match="bundled model names: coco, synth, synth-fp32"):
        resolve_model("nosuchmodel")
    det = Detector("synth", threads=1)
    frame = np.zeros((72, 128, 3), np.uint8)
    dets, reid = det.detect(frame)
    assert reid is not None and dets.embeddings.shape[1] == reid.reid_dim == 128
    for bad, needle in ((np.zeros((72, 128), np.uint8), "expected shape (H, W, 3)"),
                        (np.zeros((72, 128, 3), np.float32), "expected dtype uint8"),
                        ([[0, 0, 0]], "expected a NumPy array")):
        with pytest.raises(ValueError, match=re.escape("frame_bgr: " + needle)):
            det.detect(bad)                                   # type: ignore[arg-type]


def test_import_is_light() -> None:
    """``import amot_cli`` (as ``amot --help`` does) loads neither OpenCV nor onnxruntime."""
    code = ("import sys, amot_cli; assert 'cv2' not in sys.modules and 'onnxruntime' not in "
            "sys.modules; from amot_cli import Tracker, Detections; print('ok')")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
