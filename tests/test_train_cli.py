"""``amot train`` end to end on data written by ``amot synth --layout visdrone``, then ``amot
track`` with the model it wrote; and the command without torch."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import run_amot

pytest.importorskip("torch")
pytest.importorskip("onnx")


def test_train_on_visdrone_layout_then_track(tmp_path: Path) -> None:
    from amot_cli.detect.onnx_model import OnnxDetector

    data, run = tmp_path / "vd", tmp_path / "run"
    assert run_amot(["synth", data, "--layout", "visdrone", "--num-seqs", "2", "--frames", "6",
                     "--size", "320x192", "--seed", "3", "--quiet"]) == 0
    assert run_amot(["train", "--data", data, "--out", run, "--steps", "4", "--batch", "1", "--input", "160x96",
                     "--crop", "160x96", "--workers", "0", "--threads", "1", "--log-every", "2", "--val", data,
                     "--val-every", "4", "--val-frames", "4", "--ckpt-every", "2",
                     "--other-class-weight", "3", "--other-class-among", "car,van,truck,bus",
                     "--box-iou-weight", "0.5", "--neighbour-box-weight", "0.5"]) == 0
    records = [json.loads(line) for line in (run / "train.log").read_text().splitlines()]
    steps = [r for r in records if "loss" in r]
    assert [r["step"] for r in steps] == [2, 4]
    assert all(r[k] > 0 for r in steps for k in ("hm", "wh", "giou", "neighbour_box", "wholemap", "nce"))
    val = [r for r in records if "val" in r]
    assert val and set(val[-1]["val"]["reid"]) == {"1", "3"} and "car" in val[-1]["val"]["ap50"]
    for name in ("model.onnx", "model-int8.onnx", "best.pt", "last.pt", "MODEL_CARD.md"):
        assert (run / name).exists(), name
    det = OnnxDetector(run / "model-int8.onnx", threads=1)
    assert det.meta.classes == ("pedestrian", "car", "van", "truck", "bus") and det.meta.input_hw == (96, 160)
    assert "init synth" in det.meta.source
    card = (run / "MODEL_CARD.md").read_text()
    assert "amot train --data" in card and "heatmap negatives among car, van, truck, bus" in card
    assert "GIoU x0.5 on the centre box; the box terms also at the 8 cells around each centre, x0.5" in card
    out = tmp_path / "tracks"
    assert run_amot(["track", data / "sequences", "-o", out, "--model", run / "model-int8.onnx",
                     "--no-save-video", "--quiet", "--threads", "1"]) == 0
    assert len(list(out.rglob("*.txt"))) == 2


def test_bad_options_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_amot(["train", "--out", tmp_path / "r", "--steps", "1", "--input", "160x100"]) == 2
    assert "multiples of 32" in capsys.readouterr().err
    assert run_amot(["train", "--out", tmp_path / "r", "--steps", "1", "--data", tmp_path]) == 2
    err = capsys.readouterr().err
    assert err.startswith("amot: error: ") and "not a VisDrone-MOT" in err and err.count("\n") == 1
    assert run_amot(["train", "--out", tmp_path / "r", "--epochs", "1"]) == 2
    assert "--epochs needs --data" in capsys.readouterr().err
    assert run_amot(["train", "--out", tmp_path / "r", "--steps", "1", "--other-class-among", "car,boat"]) == 2
    assert "--other-class-among: boat not among the classes" in capsys.readouterr().err


def test_resume_continues_the_run_where_it_stopped(tmp_path: Path, capsys) -> None:
    """--resume continues the steps, the log and the run's own letterbox (not --input's default)."""
    import torch

    run = tmp_path / "run"
    args = ["train", "--out", run, "--batch", "1", "--crop", "160x96", "--workers", "0",
            "--threads", "1", "--log-every", "1", "--ckpt-every", "1", "--no-int8", "--init", "none"]
    assert run_amot(args + ["--input", "160x96", "--steps", "2"]) == 0
    assert run_amot(args + ["--input", "160x96", "--steps", "3"]) == 2  # a fresh start into the run folder is refused
    capsys.readouterr()
    assert run_amot(args + ["--steps", "3", "--resume"]) == 0
    assert "resumed" in capsys.readouterr().out
    steps = [json.loads(line)["step"] for line in (run / "train.log").read_text().splitlines()]
    assert steps == [1, 2, 3]
    last = torch.load(run / "last.pt", weights_only=False)
    assert last["step"] == 3 and last["config"]["input_hw"] == "(96, 160)"


def _fake_run(out: Path, arch: str) -> None:
    import torch

    out.mkdir()
    torch.save({"model": {"x": torch.zeros(2)}, "arch": arch, "loss": {}}, out / "last.pt")


@pytest.mark.parametrize("case, needle", [
    ("device", "--device foo: expected cpu, cuda or cuda:N"),
    ("portrait", "--crop 256x448: sizes are WIDTHxHEIGHT, so this is 256 wide and 448 high (portrait); did you mean 448x256?"),
    ("no data", "nothing to train on: give --data DIR or a positive --synth-ratio"),
    ("text init", "is not a readable torch checkpoint"),
    ("tensor init", "tensor.pt is not an amot train checkpoint (no 'model' state dict)"),
    ("resume nothing", "--resume: {out}/last.pt does not exist (nothing to continue)"),
    ("resume damaged", "--resume: {out}/last.pt is not a readable torch checkpoint"),
    ("resume foreign", "--resume: {out}/last.pt does not match --arch jde-small-hc: 138 missing keys (stem.0.weight"),
    ("resume other arch", "--resume: {out}/last.pt is a jde-medium run; resume it with --arch jde-medium"),
    ("old run", "--out {out} already holds a run (last.pt): give --resume to continue it, or another --out"),
])
def test_bad_runs_fail_before_training_in_one_line(tmp_path: Path, capsys, case: str, needle: str) -> None:
    """Each mistake is one line and exit 2 before a step is taken; a failed fresh start leaves no
    run folder behind."""
    import torch

    out = tmp_path / "r"
    args = ["train", "--out", out, "--steps", "1"]
    if case == "device":
        args += ["--device", "foo"]
    elif case == "portrait":
        args += ["--crop", "256x448"]
    elif case == "no data":
        args += ["--synth-ratio", "0"]
    elif case == "text init":
        (tmp_path / "bad.pt").write_text("garbage")
        args += ["--init", tmp_path / "bad.pt"]
    elif case == "tensor init":
        torch.save(torch.zeros(3), tmp_path / "tensor.pt")
        args += ["--init", tmp_path / "tensor.pt"]
    elif case == "resume nothing":
        args += ["--resume"]
    elif case == "resume damaged":
        out.mkdir()
        (out / "last.pt").write_text("x")
        args += ["--resume"]
    elif case == "resume foreign":
        _fake_run(out, "jde-small-hc")
        args += ["--resume"]
    elif case == "resume other arch":
        _fake_run(out, "jde-medium")
        args += ["--resume", "--arch", "jde-small"]
    elif case == "old run":
        _fake_run(out, "jde-small-hc")
    assert run_amot(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("amot: error: ") and needle.format(out=out) in err[0], err
    if "resume" not in case and case != "old run":
        assert not out.exists()


HIDE_TORCH = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('torch', 'onnx'):
            raise ModuleNotFoundError(name)
        return None
sys.meta_path.insert(0, Hide())
import amot_cli.cli, amot_cli.commands.train_cmd
assert 'torch' not in sys.modules
from amot_cli.cli import main
main(['train', '--out', sys.argv[1], '--steps', '1'])
"""


def test_without_torch_it_says_how_to_install(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", HIDE_TORCH, str(tmp_path / "r")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == "amot: error: amot train needs torch and onnx: pip install 'amot[export]'"


def test_vehicle_shares_fix_the_named_types_and_split_the_rest() -> None:
    from amot_cli.commands.train_cmd import _vehicle_shares
    from amot_cli.errors import AmotError

    # defaults car .62 van .16 truck .11 bus .11; van .3 and bus .25 leave .45 for car:truck = .62:.11
    car, van, truck, bus = _vehicle_shares("van=0.3,bus=0.25")
    assert (van, bus) == (0.3, 0.25)
    assert car == pytest.approx(0.45 * 0.62 / 0.73) and truck == pytest.approx(0.45 * 0.11 / 0.73)
    assert _vehicle_shares("car=0.25,van=0.25,truck=0.25,bus=0.25") == (0.25, 0.25, 0.25, 0.25)
    for bad in ("van=0.8,bus=0.3", "car=0.5,van=0.1,truck=0.1,bus=0.1", "lorry=0.2", "van=x"):
        with pytest.raises(AmotError):
            _vehicle_shares(bad)


def test_jde_loss_options_are_refused_for_nanodet(tmp_path: Path, capsys) -> None:
    for option in (["--box-iou-weight", "1"], ["--neighbour-box-weight", "1"], ["--other-class-weight", "2"],
                   ["--class-weight", "van=2"], ["--id-classifier"]):
        code = run_amot(["train", "--init", "coco", "--out", tmp_path / "r", "--steps", "1", *option])
        assert code == 2
        err = capsys.readouterr().err.strip()
        assert err == (f"amot: error: {option[0]}: options of the JDE losses; nanodet trains with GFL's losses "
                       "(which have their own GIoU term) and a training-free appearance map"), err
