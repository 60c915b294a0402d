"""DLA-34 (DCNv2) torch model, checkpoint loading, ONNX export, int8 and ``amot export``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from click.testing import CliRunner  # noqa: E402

from amot_cli.cli import cli  # noqa: E402
from amot_cli.detect.model_meta import VISDRONE_TEN, ModelMeta  # noqa: E402
from amot_cli.errors import AmotError  # noqa: E402
from export.checkpoint import load_checkpoint  # noqa: E402
from export.dcn import DCN, deform_conv2d_reference  # noqa: E402
from export.dla34 import AMOT_HEADS, build_dla34, fold_dcn_batchnorm  # noqa: E402
from export.onnx_export import export_onnx  # noqa: E402
from export.quantize import quantize_int8  # noqa: E402

KEYS_FILE = Path(__file__).parent / "data" / "dla34_keys.txt"
SMALL_HW = (192, 256)  # multiples of 32; keeps CPU time low
HEADS = ("hm", "wh", "reg", "id")


def _randomize(model: torch.nn.Module, seed: int) -> None:
    """Non-trivial BN statistics and DCN offsets/masks so every path carries signal."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                n = mod.num_features
                mod.running_mean.copy_(torch.randn(n, generator=gen) * 0.1)
                mod.running_var.copy_(torch.rand(n, generator=gen) + 0.5)
                mod.weight.copy_(torch.rand(n, generator=gen) + 0.5)
                mod.bias.copy_(torch.randn(n, generator=gen) * 0.1)
            elif isinstance(mod, DCN):
                w = mod.conv_offset_mask.weight
                w.copy_(torch.randn(w.shape, generator=gen) * 0.02)
                mod.conv_offset_mask.bias.copy_(torch.randn(w.shape[0], generator=gen))


def _fairmot_checkpoint(model: torch.nn.Module, path: Path) -> Path:
    """Save like FairMOT's ``save_model`` (DataParallel prefix, epoch, optimizer, base.fc)."""
    state = {"module." + k: v for k, v in model.state_dict().items()}
    state["module.base.fc.weight"] = torch.zeros(1000, 512, 1, 1)
    state["module.base.fc.bias"] = torch.zeros(1000)
    torch.save({"epoch": 30, "state_dict": state,
                "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4}]}}, path)
    return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("dla34")
    torch.manual_seed(0)
    original = build_dla34()
    _randomize(original, seed=1)
    ckpt = _fairmot_checkpoint(original, tmp / "model_last.pth")
    loaded = load_checkpoint(ckpt)
    meta = ModelMeta(input_hw=SMALL_HW, classes=tuple(VISDRONE_TEN), source="test dla34")
    report = export_onnx(fold_dcn_batchnorm(loaded.model), tmp / "dla34.onnx", meta,
                         sample_hw=SMALL_HW)
    return {"tmp": tmp, "ckpt": ckpt, "original": original, "loaded": loaded, "meta": meta,
            "report": report, "path": report.path}


def _torch_heads(model: torch.nn.Module, x: np.ndarray) -> dict[str, np.ndarray]:
    with torch.no_grad():
        out = model(torch.from_numpy(x))
    out["hm"] = torch.sigmoid(out["hm"])
    return {k: out[k].numpy() for k in HEADS}


def test_state_dict_matches_published_key_list() -> None:
    expected = []
    for line in KEYS_FILE.read_text().splitlines():
        if line and not line.startswith("#"):
            name, shape = line.split()
            expected.append((name, () if shape == "-" else tuple(int(v) for v in shape.split(","))))
    ours = [(k, tuple(v.shape)) for k, v in build_dla34(AMOT_HEADS).state_dict().items()]
    assert len(expected) == 402
    assert ours == expected


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_dcn_matches_onnx_reference_and_onnxruntime(tmp_path: Path) -> None:
    from onnx.reference.ops.op_deform_conv import _deform_conv_implementation

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(1, 4, 7, 9, generator=gen, dtype=torch.float64)
    off = torch.randn(1, 36, 4, 5, generator=gen, dtype=torch.float64) * 3
    mask = torch.rand(1, 18, 4, 5, generator=gen, dtype=torch.float64)
    w = torch.randn(5, 4, 3, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(5, generator=gen, dtype=torch.float64)
    ours = deform_conv2d_reference(x, off, mask, w, b, (2, 2), (1, 1), (1, 1), offset_group=2)
    ref = _deform_conv_implementation(x.numpy(), w.numpy(), off.numpy(), b.numpy(),
                                      mask.numpy(), [1, 1], 1, [3, 3], 2, [1, 1, 1, 1], [2, 2])
    assert np.abs(ours.numpy() - ref).max() < 1e-4

    dcn = DCN(8, 6).eval()
    with torch.no_grad():
        dcn.conv_offset_mask.weight.normal_(0, 0.3, generator=gen)
        dcn.conv_offset_mask.bias.normal_(0, 1, generator=gen)
    path = tmp_path / "dcn.onnx"
    torch.onnx.export(dcn, (torch.rand(1, 8, 10, 12),), str(path), dynamo=False,
                      opset_version=19, input_names=["x"], dynamic_axes={"x": {2: "h", 3: "w"}},
                      external_data=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    xi = torch.rand(1, 8, 11, 13, generator=gen)
    with torch.no_grad():
        want = dcn(xi).numpy()
    assert np.abs(sess.run(None, {"x": xi.numpy()})[0] - want).max() < 1e-4


def test_checkpoint_export_matches_torch(exported: dict) -> None:
    loaded = exported["loaded"]
    assert loaded.heads == {"hm": 10, "wh": 2, "id": 128, "reg": 2}
    assert loaded.epoch == 30
    assert set(loaded.dropped) == {"base.fc.weight", "base.fc.bias"}
    report = exported["report"]
    assert set(report.max_abs_diff) == set(HEADS)
    assert all(d <= 1e-4 for d in report.max_abs_diff.values()), report.max_abs_diff
    # Against the original (un-folded, pre-save) weights too.
    x = np.random.default_rng(3).random((1, 3, *SMALL_HW), dtype=np.float32)
    sess = ort.InferenceSession(str(exported["path"]), providers=["CPUExecutionProvider"])
    got = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"images": x})))
    want = _torch_heads(exported["original"], x)
    for k in HEADS:
        assert got[k].shape == want[k].shape
        assert np.abs(got[k] - want[k]).max() <= 1e-4, k


def test_metadata_dynamic_shapes_and_deformconv(exported: dict) -> None:
    model = onnx.load(str(exported["path"]))
    props = {p.key: p.value for p in model.metadata_props}
    assert props == exported["meta"].to_props()
    meta = ModelMeta.from_props(props)
    assert meta.hm_sigmoid and meta.input_hw == SMALL_HW and meta.reid_dim == 128
    assert json.loads(props["amot.classes"]) == VISDRONE_TEN
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 19
    assert sum(n.op_type == "DeformConv" for n in model.graph.node) == 16
    assert [i.name for i in model.graph.input] == ["images"]
    assert [o.name for o in model.graph.output] == list(HEADS)
    sess = ort.InferenceSession(str(exported["path"]), providers=["CPUExecutionProvider"])
    for h, w in ((128, 160), (224, 320)):
        outs = sess.run(None, {"images": np.zeros((1, 3, h, w), np.float32)})
        assert [o.shape for o in outs] == [(1, c, h // 4, w // 4) for c in (10, 2, 2, 128)]
        assert 0.0 <= outs[0].min() and outs[0].max() <= 1.0  # hm after sigmoid


def test_bad_checkpoint_lists_problems(exported: dict, tmp_path: Path) -> None:
    state = torch.load(exported["ckpt"], weights_only=True)["state_dict"]
    state = {k[len("module."):]: v for k, v in state.items()}
    state["hm.2.weight"] = torch.zeros(3, 256, 1, 1)  # heads inferred: hm=3, but bias says 10
    del state["base.level2.root.conv.weight"]
    del state["dla_up.ida_0.proj_1.conv.weight"]
    state["extra.thing"] = torch.zeros(1)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(AmotError) as err:
        load_checkpoint(tmp_path / "bad.pth")
    msg = str(err.value)
    assert "2 missing keys" in msg and "base.level2.root.conv.weight" in msg
    assert "1 unexpected keys (extra.thing)" in msg
    assert "1 shape mismatches" in msg and "hm.2.bias" in msg
    no_id = {k: v for k, v in state.items() if not k.startswith("id.")}
    torch.save(no_id, tmp_path / "no_id.pth")
    with pytest.raises(AmotError, match="no id head"):
        load_checkpoint(tmp_path / "no_id.pth")


def test_cli_export(exported: dict, tmp_path: Path) -> None:
    out = tmp_path / "cli.onnx"
    args = ["export", "dla34", "--checkpoint", str(exported["ckpt"]), "--out", str(out),
            "--classes", "visdrone", "--input", "160x128"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output + repr(result.exception)
    assert "max |diff|" in result.output and str(out) in result.output
    props = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert props["amot.input_size"] == "128x160"
    assert "model_last.pth" in props["amot.source"] and "epoch 30" in props["amot.source"]
    bad = CliRunner().invoke(cli, args[:-4] + ["--classes", "car,bus"])
    assert isinstance(bad.exception, AmotError) and "10 channels" in str(bad.exception)


def test_cli_export_option_mistakes_fail_before_exporting(exported: dict, tmp_path: Path) -> None:
    from conftest import run_amot

    out = tmp_path / "x.onnx"
    base = ["export", "dla34", "--checkpoint", exported["ckpt"], "--out", out, "--input", "160x128"]
    empty = tmp_path / "empty"
    empty.mkdir()
    for extra in (["--int8", "--calib", empty],             # no calibration frames: before the export
                  ["--calib", empty],                       # --calib without --int8
                  ["--int8", "--calib-frames", "0"], ["--opset", "17"]):
        assert run_amot(base + extra) == 2, extra
        assert not out.exists(), extra
    nanodet = ["export", "nanodet", "--weights", exported["ckpt"], "--out", out]
    for extra in (["--classes", "car"], ["--source", "x"], ["--opset", "20"]):
        assert run_amot(nanodet + extra) == 2, extra
        assert not out.exists(), extra


def test_cli_without_torch_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from amot_cli.commands import export_cmd

    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(AmotError, match=r"pip install 'amot\[export\]'"):
        export_cmd._import_export_modules()


def _calibration_frames(n: int) -> list[np.ndarray]:
    try:
        from amot_cli.synth import render_frames

        return render_frames(preset="uav", seed=0, num_frames=n, size=(320, 192))
    except ImportError:
        rng = np.random.default_rng(0)
        return [rng.integers(0, 256, (192, 320, 3), dtype=np.uint8) for _ in range(n)]


def test_int8_quantization_runs(exported: dict) -> None:
    target = exported["tmp"] / "dla34.int8.onnx"
    report = quantize_int8(exported["path"], target, _calibration_frames(3))
    assert report.int8_bytes < report.fp32_bytes / 2
    assert len(report.excluded_nodes) == 5  # hm conv + its sigmoid, id, wh and reg convs
    model = onnx.load(str(target))
    props = {p.key: p.value for p in model.metadata_props}
    assert "int8" in props["amot.source"] and props["amot.classes"] == json.dumps(VISDRONE_TEN)
    assert any(n.op_type == "QuantizeLinear" for n in model.graph.node)
    sess = ort.InferenceSession(str(target), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, *SMALL_HW), dtype=np.float32)
    outs = sess.run(None, {"images": x})
    h, w = SMALL_HW[0] // 4, SMALL_HW[1] // 4
    assert [o.shape for o in outs] == [(1, c, h, w) for c in (10, 2, 2, 128)]
    assert all(np.isfinite(o).all() for o in outs)
