"""CI gating (--min/--max), --eval on the written files, batch summaries, one-line stderr."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import make_contract_model, run_amot
from amot_cli.io.video_writer import H264Writer
from amot_cli.synth.writer import write_sequences

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures" / "metrics"


def _overall_hota(tmp_path: Path) -> float:
    out = tmp_path / "m.json"
    assert run_amot(["eval", FIXTURES / "mot", FIXTURES / "mot_pred", "--json", out]) == 0
    return 100 * json.loads(out.read_text())["combined"]["all"]["HOTA"]


def test_eval_min_gates(tmp_path: Path, capsys) -> None:
    hota = _overall_hota(tmp_path)            # TrackEval's numbers: tests/test_metrics.py
    capsys.readouterr()
    args = ["eval", FIXTURES / "mot", FIXTURES / "mot_pred"]
    low, high = round(hota - 0.01, 3), round(hota + 0.01, 3)
    assert run_amot(args + ["--min", f"HOTA={low}", "--max", "IDs=14"]) == 0     # 14 IDSW
    assert "gates: passed" in capsys.readouterr().out
    assert run_amot(args + ["--min", f"hota={high}", "--min", "IDF1=99", "--max", "IDs=13",
                            "--min", "MOTA=1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("amot: error: gates failed: ")
    assert f"HOTA {hota:.3f} < {high:g} (--min)" in err[0]
    assert "IDF1" in err[0] and "IDs 14 > 13 (--max)" in err[0] and "MOTA" not in err[0]
    for bad, needle in (("HOTA", "expected METRIC=VALUE"), ("HOTO=3", "unknown metric 'HOTO'"),
                        ("HOTA=x", "'x' is not a number")):
        assert run_amot(args + ["--min", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_contract_model(tmp_path_factory.mktemp("m") / "toy.onnx", input_hw=(96, 160))


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synth clip with its ground truth beside it (clip.mp4 + clip.gt.txt), and broken ones."""
    root = tmp_path_factory.mktemp("clips")
    write_sequences(root / "seqs", 1, 12, seed=12, preset="uav", size=(320, 192), video=True)
    seq = root / "seqs" / "synth-uav-s12-00"
    (root / "seqs" / "synth-uav-s12-00.mp4").rename(root / "clip.mp4")
    (root / "clip.gt.txt").write_bytes((seq / "gt" / "gt.txt").read_bytes())
    gt = np.loadtxt(root / "clip.gt.txt", delimiter=",")
    # trees cover most of so small a world: the clip must keep pedestrians (what --format mot
    # evaluates) that are visible enough to be evaluated
    assert ((gt[:, 6] == 1) & (gt[:, 7] == 1)).sum() >= 20
    rng = np.random.default_rng(1)
    writer = H264Writer(root / "full.mp4", 25.0)
    for _ in range(30):
        writer.write(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    writer.close()
    data = (root / "full.mp4").read_bytes()
    (root / "half.mp4").write_bytes(data[: len(data) * 6 // 10])
    writer = H264Writer(root / "one_frame.mp4", 25.0)
    writer.write(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    writer.close()
    (root / "text.mp4").write_text("not a video\n")
    (root / "random.mp4").write_bytes(rng.integers(0, 256, 20000, dtype=np.uint8).tobytes())
    return root


def test_track_eval_is_eval_of_the_written_file(clips: Path, model: Path, tmp_path: Path,
                                                 capsys) -> None:
    out = tmp_path / "out"
    assert run_amot(["track", clips / "clip.mp4", "--model", model, "-o", out, "--eval",
                     "--no-save-video", "--quiet"]) == 0
    tracked = capsys.readouterr().out
    assert run_amot(["eval", clips / "clip.gt.txt", out / "clip.txt"]) == 0
    evaluated = capsys.readouterr().out
    row = [line for line in tracked.splitlines() if line.startswith("clip ")]
    assert row and row == [line for line in evaluated.splitlines() if line.startswith("clip ")]
    summary = json.loads((out / "summary.json").read_text())
    m = summary["evaluation"]["mot"]
    assert set(m["sequences"]) == {"clip"} and 0 <= m["combined"]["all"]["HOTA"] <= 1
    assert f"{100 * m['combined']['all']['HOTA']:.3f}" == row[0].split()[1]
    # the same run as a CI gate: an impossible bound fails with exit 1, recorded in summary
    capsys.readouterr()
    assert run_amot(["track", clips / "clip.mp4", "--model", model, "-o", tmp_path / "g",
                     "--min", "HOTA=101", "--no-save-video", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "HOTA" in err[0] and "< 101 (--min)" in err[0]
    gates = json.loads((tmp_path / "g" / "summary.json").read_text())["evaluation"]["mot"]["gates"]
    assert gates == [{"metric": "HOTA", "kind": "min", "bound": 101.0, "passed": False,
                      "value": gates[0]["value"]}]


def test_batch_summary_lists_every_source(clips: Path, model: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code = run_amot(["track", clips / "text.mp4", clips / "one_frame.mp4", clips / "half.mp4",
                     "--model", model, "-o", out, "--no-save-video"])
    captured = capsys.readouterr()
    assert code == 2
    assert "tracking 3 source(s) (1 could not be opened)" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(s["name"] for s in summary["sequences"]) == ["half", "one_frame"]
    failures = {Path(f["source"]).name: f for f in summary["failures"]}
    assert set(failures) == {"text.mp4", "half.mp4"}
    assert failures["half.mp4"]["status"] == "partial" and failures["text.mp4"]["status"] == "failed"
    err = captured.err.strip().splitlines()
    assert err[-1] == f"amot: error: 2 of 3 sources failed; the other results are in {out}"
    half = next(line for line in err if "half.mp4" in line)
    assert half.startswith(f"amot: failed: {clips / 'half.mp4'}: frame ") and ": half:" not in half
    text = next(line for line in err if "text.mp4" in line)
    assert text.count("text.mp4") == 1 and "not a readable video" in text


def test_single_failing_source_is_one_line(clips: Path, model: Path, tmp_path: Path, capsys) -> None:
    assert run_amot(["track", clips / "half.mp4", "--model", model, "-o", tmp_path / "o",
                     "--no-save-video", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"amot: error: {clips / 'half.mp4'}: frame ")
    assert "others" not in err[0] and "the frames before it are tracked in" in err[0]


def _amot_subprocess(args: list[str], cwd: Path = REPO) -> subprocess.CompletedProcess:
    """The real entry point in a child process: stderr includes what C libraries print."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("OPENCV_LOG_LEVEL", None)
    code = "import sys; from amot_cli.cli import main; main(sys.argv[1:])"
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=cwd)


def test_random_bytes_video_one_stderr_line_and_debug_exit_code(clips: Path, model: Path,
                                                                 tmp_path: Path) -> None:
    args = ["track", clips / "random.mp4", "--model", model, "-o", tmp_path / "o", "--quiet"]
    res = _amot_subprocess(args)
    assert res.returncode == 2
    assert res.stderr.splitlines() == [f"amot: error: {clips / 'random.mp4'}: not a readable video"]
    debug = _amot_subprocess(["--debug"] + args)
    assert debug.returncode == 2 and "Traceback" in debug.stderr
    assert debug.stderr.strip().splitlines()[-1] == res.stderr.strip()


def test_eval_visdrone_rules_on_synth_ground_truth(tmp_path: Path, capsys) -> None:
    root = tmp_path / "synth"
    write_sequences(root, 1, 6, seed=3, preset="uav", size=(320, 192))
    seq = root / "synth-uav-s3-00"
    pred = tmp_path / "pred"
    pred.mkdir()
    rows = [line.split(",") for line in (seq / "gt" / "gt.txt").read_text().splitlines()]
    lines = [",".join(r) for r in rows if r[7] != "0" and r[6] != "0"]   # objects, evaluated
    # the ground truth itself as the prediction: VisDrone rules give a perfect score
    (pred / f"{seq.name}.txt").write_text("".join(",".join(line.split(",")[:8]) + ",-1,-1\n"
                                                  for line in lines))
    assert run_amot(["eval", root, pred, "--format", "visdrone", "--min", "MOTA=100"]) == 0
    out = capsys.readouterr().out
    assert "format: visdrone" in out and seq.name in out


def test_eval_names_a_clip_ground_truth_after_the_clip(clips: Path, tmp_path: Path, capsys) -> None:
    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / "clip.txt").write_text("1,1,10,10,20,20,0.9,4,-1,-1\n")
    assert run_amot(["eval", clips / "clip.gt.txt", pred]) == 0
    out = capsys.readouterr().out
    assert any(line.startswith("clip ") for line in out.splitlines()) and "clip.gt" not in out


@pytest.mark.parametrize("value, needle", [("384x672", "did you mean 672x384"),
                                           ("672", "expected WIDTHxHEIGHT"),
                                           ("100x100", "multiples of 32")])
def test_input_size_is_width_by_height(clips: Path, value: str, needle: str, tmp_path: Path,
                                       capsys) -> None:
    model = make_contract_model(tmp_path / "m.onnx", input_hw=(96, 160))
    args = ["track", clips / "clip.mp4", "--model", model, "-o", tmp_path / "o", "--quiet",
            "--no-save-video", "--max-frames", "2"]
    assert run_amot(args + ["--input-size", "160x96"]) == 0
    capsys.readouterr()
    assert run_amot(args + ["--overwrite", "--input-size", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_info_without_onnx_package(tmp_path: Path) -> None:
    """``amot info`` on the README's install (no ``onnx``): opset and int8 lines still there,
    dynamic dims named by their role, not by the exporter."""
    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "onnx.py").write_text("raise ImportError('onnx is not installed')\n")
    env = {**os.environ, "PYTHONPATH": f"{blocker}{os.pathsep}{REPO}"}
    code = "import sys; from amot_cli.cli import main; main(sys.argv[1:])"
    res = subprocess.run([sys.executable, "-c", code, "info", "synth"], capture_output=True, text=True,
                         env=env, cwd=REPO)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    import onnx  # in this (test) process only: the counts the subprocess must print without it
    ops = [n.op_type for n in onnx.load(str(REPO / "models" / "amot-synth-s-int8.onnx")).graph.node]
    dq, q = ops.count("DequantizeLinear"), ops.count("QuantizeLinear")
    assert dq > 0 and q > 0
    assert "opset:" in out and f"int8 quantised:              yes (DequantizeLinear x{dq}, QuantizeLinear x{q})" in out
    assert "images [1, 3, H, W]" in out and "hm [1, 5, H/4, W/4]" in out   # batch 1, as the input
    assert "_dim_" not in out and "out_height" not in out
    assert "input size:" in out and "736x416 (WIDTHxHEIGHT" in out


def test_no_usable_source_names_each_once(clips: Path, model: Path, tmp_path: Path, capsys) -> None:
    assert run_amot(["track", clips / "text.mp4", clips / "random.mp4", "--model", model,
                     "-o", tmp_path / "o", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("amot: error: no usable source: ")
    assert err[0].count("text.mp4") == 1 and err[0].count("random.mp4") == 1
