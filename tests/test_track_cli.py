"""amot track end to end: outputs, formats, batches with broken inputs, resume, workers, Ctrl-C."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import make_contract_model, run_amot
from amot_cli.io.mot_text import read_mot
from amot_cli.synth.writer import write_sequences

FRAMES = 10


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("track_data")
    write_sequences(root / "seqs", 2, FRAMES, seed=4, preset="uav", size=(320, 192), video=True)
    return root


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_contract_model(tmp_path_factory.mktemp("m") / "toy.onnx", input_hw=(96, 160))


def _ffprobe(video: Path) -> str:
    import imageio_ffmpeg

    return subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(video)], capture_output=True,
                          text=True).stderr


def test_track_sequence_outputs(data: Path, model: Path, tmp_path: Path, capsys) -> None:
    import imageio_ffmpeg

    seq = data / "seqs" / "synth-uav-s4-00"
    out = tmp_path / "out"
    assert run_amot(["track", seq, "--model", model, "-o", out, "--quiet", "--eval"]) == 0
    assert "HOTA" in capsys.readouterr().out  # --eval table against gt/gt.txt
    res = read_mot(out / "synth-uav-s4-00.txt")
    assert len(res) > 0 and set(np.unique(res.frames)) <= set(range(1, FRAMES + 1))
    for i in np.unique(res.ids):  # each id keeps one class
        assert len(np.unique(res.classes[res.ids == i])) == 1
    assert set(np.unique(res.classes)) <= {1, 4}  # the toy model's pedestrian, car
    video = out / "synth-uav-s4-00.mp4"
    assert imageio_ffmpeg.count_frames_and_secs(str(video))[0] == FRAMES
    info = _ffprobe(video)
    assert "h264" in info and "yuv420p" in info
    summary = json.loads((out / "summary.json").read_text())
    (entry,) = summary["sequences"]
    assert entry["status"] == "ok" and entry["frames"] == FRAMES
    assert set(entry["stage_ms"]) >= {"decode", "network", "association", "encode"}
    assert summary["tracker_config"]["amc"] is True
    assert not list(out.glob(".*"))  # no temporary files left


def test_x264_preset_reaches_the_encoder(data: Path, model: Path, tmp_path: Path) -> None:
    """x264 writes its settings into the stream (an SEI string): veryfast (default) uses
    CABAC, ultrafast does not; same tracks either way."""
    src = data / "seqs" / "synth-uav-s4-00.mp4"
    for preset, cabac in ((None, b"cabac=1"), ("ultrafast", b"cabac=0")):
        out = tmp_path / (preset or "default")
        extra = ["--x264-preset", preset] if preset else []
        assert run_amot(["track", src, "--model", model, "-o", out, "--quiet", *extra]) == 0
        assert cabac in (out / "synth-uav-s4-00.mp4").read_bytes()
    assert (tmp_path / "default" / "synth-uav-s4-00.txt").read_bytes() == \
        (tmp_path / "ultrafast" / "synth-uav-s4-00.txt").read_bytes()


def test_frame_stride_max_frames_visdrone_no_video(data: Path, model: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    args = ["track", data / "seqs" / "synth-uav-s4-01.mp4", "--model", model, "-o", out, "--quiet",
            "--frame-stride", "3", "--max-frames", "3", "--no-save-video", "--format", "visdrone",
            "--preset", "baseline"]
    assert run_amot(args) == 0
    files = sorted(p.name for p in out.iterdir())
    assert files == ["summary.json", "synth-uav-s4-01-video.txt"] or files == ["summary.json", "synth-uav-s4-01.txt"]
    txt = next(out.glob("*.txt"))
    frames = {int(line.split(",")[0]) for line in txt.read_text().splitlines()}
    assert frames <= {1, 4, 7}
    assert json.loads((out / "summary.json").read_text())["tracker_config"]["amc"] is False


@pytest.mark.parametrize("conf, low", [("0.3", 0.2), ("0.1", 0.1)])
def test_conf_sets_the_high_stage_and_caps_the_low_one(data: Path, model: Path, tmp_path: Path,
                                                       conf: str, low: float) -> None:
    out = tmp_path / "o"
    assert run_amot(["track", data / "seqs" / "synth-uav-s4-01.mp4", "--model", model, "-o", out, "--quiet",
                     "--max-frames", "2", "--no-save-video", "--conf", conf]) == 0
    cfg = json.loads((out / "summary.json").read_text())["tracker_config"]
    assert cfg["high_thresh"] == cfg["new_track_thresh"] == float(conf) and cfg["low_thresh"] == low


def test_batch_with_broken_inputs_keeps_going(data: Path, model: Path, tmp_path: Path, capsys) -> None:
    batch = tmp_path / "batch"
    batch.mkdir()
    shutil.copy(data / "seqs" / "synth-uav-s4-00.mp4", batch / "good.mp4")
    (batch / "notes.mp4").write_text("this is not a video\n")
    whole = (data / "seqs" / "synth-uav-s4-01.mp4").read_bytes()
    (batch / "cut.mp4").write_bytes(whole[: int(len(whole) * 0.6)])
    out = tmp_path / "out"
    code = run_amot(["track", batch, "--model", model, "-o", out, "--quiet"])
    err = capsys.readouterr().err
    assert code != 0
    assert "notes.mp4" in err and "cut.mp4" in err and "Traceback" not in err
    assert read_mot(out / "good.txt") is not None and (out / "good.mp4").is_file()
    summary = json.loads((out / "summary.json").read_text())
    by_name = {s["name"]: s for s in summary["sequences"]}
    assert by_name["good"]["status"] == "ok"
    if "cut" in by_name:  # the damaged video keeps what was tracked before the break
        assert by_name["cut"]["status"] == "partial" and by_name["cut"]["broke_at_frame"] > 1
        assert (out / "cut.txt").is_file()
    assert not list(out.glob(".*"))


def test_resume_skips_complete_and_workers_match(data: Path, model: Path, tmp_path: Path, capsys) -> None:
    seqs = data / "seqs"
    one, two = tmp_path / "one", tmp_path / "two"
    assert run_amot(["track", seqs, "--model", model, "-o", one, "--no-save-video", "--quiet"]) == 0
    assert run_amot(["track", seqs, "--model", model, "-o", two, "--no-save-video", "--quiet",
                     "--workers", "2", "--threads", "1"]) == 0
    names = sorted(p.name for p in one.glob("*.txt"))
    assert len(names) == 4  # two MOT sequences and their two videos
    for name in names:
        assert (one / name).read_text() == (two / name).read_text()
    (one / names[0]).unlink()
    capsys.readouterr()
    assert run_amot(["track", seqs, "--model", model, "-o", one, "--no-save-video", "--resume"]) == 0
    assert "skipping 3 complete" in capsys.readouterr().out
    assert (one / names[0]).is_file()


def test_interrupt_leaves_no_partial_files_then_resume(data: Path, model: Path, tmp_path: Path,
                                                       monkeypatch, capsys) -> None:
    from amot_cli.detect.onnx_model import OnnxDetector

    real_run = OnnxDetector.run
    calls = {"n": 0}

    def flaky_run(self, tensor):
        calls["n"] += 1
        if calls["n"] == FRAMES + 4:  # in the middle of the second sequence
            raise KeyboardInterrupt
        return real_run(self, tensor)

    monkeypatch.setattr(OnnxDetector, "run", flaky_run)
    out = tmp_path / "out"
    seqs = data / "seqs"
    code = run_amot(["track", seqs / "synth-uav-s4-00", seqs / "synth-uav-s4-01", "--model", model, "-o", out,
                     "--quiet"])
    assert code == 130 and "--resume" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "synth-uav-s4-00.mp4", "synth-uav-s4-00.txt"]
    monkeypatch.setattr(OnnxDetector, "run", real_run)
    assert run_amot(["track", seqs / "synth-uav-s4-00", seqs / "synth-uav-s4-01", "--model", model, "-o", out,
                     "--quiet", "--resume"]) == 0
    assert (out / "synth-uav-s4-01.txt").is_file() and (out / "synth-uav-s4-01.mp4").is_file()


@pytest.mark.parametrize("case", ["missing", "empty_dir", "not_onnx", "no_contract", "bad_config",
                                  "bad_yaml_key", "unwritable", "not_empty", "bad_input_size", "bad_class"])
def test_bad_input_one_line_error(case: str, data: Path, model: Path, tmp_path: Path, capsys) -> None:
    seq = data / "seqs" / "synth-uav-s4-00"
    args = ["track", seq, "--model", model, "-o", tmp_path / "out", "--quiet"]
    if case == "missing":
        args[1] = tmp_path / "nope.mp4"
    elif case == "empty_dir":
        (tmp_path / "empty").mkdir()
        args[1] = tmp_path / "empty"
    elif case == "not_onnx":
        (tmp_path / "m.onnx").write_bytes(b"\x00garbage")
        args[3] = tmp_path / "m.onnx"
    elif case == "no_contract":
        args[3] = make_contract_model(tmp_path / "plain.onnx", with_meta=False)
    elif case == "bad_config":
        (tmp_path / "c.yaml").write_text("sigma: [1, 2\n")
        args += ["--tracker-config", tmp_path / "c.yaml"]
    elif case == "bad_yaml_key":
        (tmp_path / "c.yaml").write_text("sigmaa: 3\n")
        args += ["--tracker-config", tmp_path / "c.yaml"]
    elif case == "unwritable":
        (tmp_path / "file").write_text("x")
        args[5] = tmp_path / "file" / "out"
    elif case == "not_empty":
        (tmp_path / "out").mkdir()
        (tmp_path / "out" / "x").write_text("x")
    elif case == "bad_input_size":
        args += ["--input-size", "100x100"]
    elif case == "bad_class":
        args += ["--classes", "boat"]
    assert run_amot(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("amot: error: ") and "Traceback" not in err[0]
