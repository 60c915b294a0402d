"""``amot info``: metadata, signature, int8 detection, --json, one-line errors."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from amot_cli.cli import main

pytest.importorskip("onnx")


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(args)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_info_text(contract_model: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["info", str(contract_model)], capsys)
    assert code == 0
    for text in ("toy.onnx", "96x64 (WIDTHxHEIGHT; amot.input_size 64x96 is H x W)", "pedestrian (1), car (4)", "stride:", "wh_format:",
                 "channel order:", "RGB", "pad value:", "127.5", "reid_dim:", "source:", "tests",
                 "images [1, 3, H, W]", "hm [", "id [", "opset:", "17", "int8 quantised: no",
                 "onnxruntime:", "CPUExecutionProvider"):
        assert text in out, text


def test_info_json_int8(contract_model_int8: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["info", str(contract_model_int8), "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["int8"] is True and data["quant_ops"]["QuantizeLinear"] == 1
    meta = data["metadata"]
    assert meta["contract"] == 1 and meta["input_size"] == [64, 96] and meta["stride"] == 4
    assert meta["classes"] == [{"name": "pedestrian", "visdrone_id": 1}, {"name": "car", "visdrone_id": 4}]
    assert meta["reid_dim"] == 8 and meta["hm_sigmoid"] is True and meta["wh_format"] == "wh"
    assert [o["name"] for o in data["outputs"]] == ["hm", "wh", "reg", "id"]
    assert data["inputs"][0]["name"] == "images" and data["opset"]["ai.onnx"] == 17
    assert data["size_bytes"] == contract_model_int8.stat().st_size
    assert "CPUExecutionProvider" in data["onnxruntime"]["providers"]


def test_info_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from conftest import make_contract_model

    bare = make_contract_model(tmp_path / "bare.onnx", with_meta=False)
    junk = tmp_path / "junk.onnx"
    junk.write_text("not a model")
    for path, needle in ((bare, "not an amot model"), (junk, "not a usable ONNX model"),
                         (tmp_path / "missing.onnx", "not found")):
        code, out, err = _run(["info", str(path)], capsys)
        assert code == 2 and out == "", path
        assert err.startswith("amot: error: ") and needle in err and err.count("\n") == 1, err


def test_info_default_model(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    from conftest import make_contract_model

    import amot_cli.detect.onnx_model as om

    monkeypatch.setattr(om, "model_dirs", lambda: [tmp_path])
    code, _, err = _run(["info"], capsys)
    assert code == 2 and "bundled model" in err and err.count("\n") == 1
    make_contract_model(tmp_path / om.DEFAULT_MODEL_NAME, int8=True)
    code, out, _ = _run(["info"], capsys)
    assert code == 0 and om.DEFAULT_MODEL_NAME in out and "int8 quantised: yes" in out


def test_info_lists_the_bundled_models_by_short_name(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["info", "synth"], capsys)
    assert code == 0 and "amot-synth-s-int8.onnx" in out.splitlines()[0]
    listed = out.split("bundled models:", 1)[1]
    assert "coco (default): amot-coco-nanodet-int8.onnx" in listed
    assert "synth: amot-synth-s-int8.onnx" in listed and "synthetic benchmark only" in listed


def test_python_dash_m_runs_the_amot_command(tmp_path: Path) -> None:
    """``python -m amot_cli`` is the ``amot`` command where the package is only on the path
    (a checkout on PYTHONPATH, as on a machine without pip access)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    done = subprocess.run([sys.executable, "-m", "amot_cli", "synth", str(tmp_path / "s"), "--preset", "easy",
                           "--num-seqs", "1", "--frames", "2"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert len(list((tmp_path / "s").rglob("*.jpg"))) == 2
    bad = subprocess.run([sys.executable, "-m", "amot_cli", "track", str(tmp_path / "missing.mp4")], cwd=tmp_path,
                         env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
