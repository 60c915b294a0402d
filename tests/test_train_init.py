"""Initialising a JDE network from another file: the folded bundled ONNX reproduced in torch,
class heads remapped by name, added branches (hm context, stride-2 skip) that start as their
source and survive export -> load, and the architecture and input size read off a file."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from export.jde_small import DEFAULT_CLASSES  # noqa: E402


def test_folded_onnx_reproduces_the_bundled_model() -> None:
    ort = pytest.importorskip("onnxruntime")
    from amot_cli.detect.onnx_model import default_model_path
    from export.arch import jde_arch_of
    from export.jde_small import build, load_folded_onnx

    path = default_model_path("amot-synth-s.onnx")
    assert jde_arch_of(str(path)) == "jde-small-hcf"  # stage 10 on (models/README.md)
    model = build("jde-small-hcf", len(DEFAULT_CLASSES))
    assert load_folded_onnx(model, str(path)) == []
    x = torch.rand(1, 3, 64, 96)
    out = model.eval()(x)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    ref = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"images": x.numpy()})))
    np.testing.assert_allclose(torch.sigmoid(out["hm"]).detach().numpy(), ref["hm"], atol=1e-5)
    np.testing.assert_allclose(out["id"].detach().numpy(), ref["id"], atol=1e-4)
    with pytest.raises(ValueError, match="stride-2 skip"):  # jde-small(-hc) cannot hold the skip
        load_folded_onnx(build("jde-small-hc", len(DEFAULT_CLASSES)), str(path))


def test_class_heads_are_remapped_by_name() -> None:
    from export.jde_small import build
    from export.train import transfer_hm

    src = build("jde-small", 5)
    dst = build("jde-small", 3)
    fresh = dst.heads["hm"].weight.detach().clone()
    copied = transfer_hm(dst, src.state_dict(), list(DEFAULT_CLASSES), ("bus", "tricycle", "car"))
    assert copied == ["bus", "car"]
    w_src, w_dst = src.heads["hm"].weight.detach(), dst.heads["hm"].weight.detach()
    assert torch.equal(w_dst[0], w_src[4]) and torch.equal(w_dst[2], w_src[1])
    assert torch.equal(w_dst[1], fresh[1])  # a class the source lacks keeps its initialisation
    assert torch.equal(dst.heads["id"].weight, src.heads["id"].weight)


def test_hm_context_branch_starts_as_its_source_and_round_trips(tmp_path) -> None:
    """jde-small-hc from a jde-small file: the same outputs (the branch's last conv is zero);
    trained (non-zero) branch: export -> load_folded_onnx reproduces it; a jde-small cannot take it."""
    ort = pytest.importorskip("onnxruntime")
    from amot_cli.detect.model_meta import ModelMeta
    from export.jde_small import build, load_folded_onnx
    from export.onnx_export import export_onnx

    meta = ModelMeta(input_hw=(64, 96), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="test")
    torch.manual_seed(0)
    source = build("jde-small", len(DEFAULT_CLASSES)).eval()
    export_onnx(source, tmp_path / "fresh.onnx", meta)  # untrained: its equal zero biases are shared
    assert load_folded_onnx(build("jde-small", len(DEFAULT_CLASSES)), str(tmp_path / "fresh.onnx")) == []
    for bn in (m for m in source.modules() if isinstance(m, torch.nn.BatchNorm2d)):  # as if trained
        bn.running_mean.normal_(0, 0.1), bn.running_var.uniform_(0.5, 2), bn.bias.data.normal_(0, 0.1)
    path = tmp_path / "plain.onnx"  # a jde-small file, as the bundled model was up to stage 8
    export_onnx(source, path, meta)
    plain, hc = build("jde-small", len(DEFAULT_CLASSES)), build("jde-small-hc", len(DEFAULT_CLASSES))
    assert load_folded_onnx(plain, str(path)) == [] and load_folded_onnx(hc, str(path)) == []
    assert load_folded_onnx(build("jde-small", 3), str(path)) == ["hm"]  # another class count keeps its hm
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        a, b = plain.eval()(x), hc.eval()(x)
        assert all(torch.equal(a[k], b[k]) for k in a)
        torch.manual_seed(1)
        torch.nn.init.normal_(hc.hm_context[2].weight, std=0.05)
        moved = hc(x)["hm"]
    assert float((moved - a["hm"]).abs().max()) > 1e-3  # the branch adds to the class logits
    out = tmp_path / "hc.onnx"
    export_onnx(hc, out, meta)
    again = build("jde-small-hc", len(DEFAULT_CLASSES))
    assert load_folded_onnx(again, str(out)) == []
    with torch.no_grad():
        np.testing.assert_allclose(again.eval()(x)["hm"].numpy(), moved.numpy(), atol=1e-4)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    ref = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"images": x.numpy()})))
    np.testing.assert_allclose(ref["hm"], torch.sigmoid(moved).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="hm context"):
        load_folded_onnx(build("jde-small", len(DEFAULT_CLASSES)), str(out))
    from export.arch import jde_arch_of  # amot train's default --arch follows the --init file

    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    assert jde_arch_of(str(out)) == "jde-small-hc" and jde_arch_of(str(path)) == "jde-small"
    assert jde_arch_of(str(tmp_path / "junk.onnx")) == jde_arch_of("none") == "jde-small"
    from export.arch import input_hw_of  # and its default --input follows the file's input size

    ck = tmp_path / "run.pt"
    torch.save({"model": {}, "config": {"input_hw": str((448, 800))}}, ck)
    assert input_hw_of(out) == meta.input_hw and input_hw_of(ck) == (448, 800)
    torch.save({"model": {}, "config": {"init": "x"}}, ck)  # a checkpoint that records none
    assert input_hw_of(ck) is None and input_hw_of(tmp_path / "junk.onnx") is None
    assert input_hw_of("none") is input_hw_of("coco") is input_hw_of(tmp_path / "missing.pt") is None


def test_stride2_skip_starts_as_its_source_and_round_trips(tmp_path) -> None:
    """jde-small-hcf from a jde-small-hc file: the same outputs (the skip conv is zero); a trained
    skip moves every head and survives export -> load_folded_onnx; a jde-small-hc cannot take it."""
    ort = pytest.importorskip("onnxruntime")
    from amot_cli.detect.model_meta import ModelMeta
    from export.arch import jde_arch_of
    from export.jde_small import build, load_folded_onnx
    from export.onnx_export import export_onnx

    meta = ModelMeta(input_hw=(64, 96), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="test")
    torch.manual_seed(0)
    hc = build("jde-small-hc", len(DEFAULT_CLASSES)).eval()
    torch.nn.init.normal_(hc.hm_context[2].weight, std=0.05)
    path = tmp_path / "hc.onnx"
    export_onnx(hc, path, meta)
    hcf = build("jde-small-hcf", len(DEFAULT_CLASSES))
    assert load_folded_onnx(hcf, str(path)) == [] and not hcf.fine.weight.any()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        a, b = hc(x), hcf.eval()(x)
        np.testing.assert_allclose(b["wh"].numpy(), a["wh"].numpy(), atol=1e-5)
        np.testing.assert_allclose(b["hm"].numpy(), a["hm"].numpy(), atol=1e-5)
        torch.nn.init.normal_(hcf.fine.weight, std=0.05)
        moved = hcf(x)
    assert all(float((moved[k] - a[k]).abs().max()) > 1e-4 for k in ("hm", "wh", "reg", "id"))
    out = tmp_path / "hcf.onnx"
    export_onnx(hcf, out, meta)
    again = build("jde-small-hcf", len(DEFAULT_CLASSES))
    assert load_folded_onnx(again, str(out)) == []
    with torch.no_grad():
        np.testing.assert_allclose(again.eval()(x)["reg"].numpy(), moved["reg"].numpy(), atol=1e-4)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    ref = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"images": x.numpy()})))
    np.testing.assert_allclose(ref["wh"], moved["wh"].numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="stride-2 skip"):
        load_folded_onnx(build("jde-small-hc", len(DEFAULT_CLASSES)), str(out))
    assert jde_arch_of(str(out)) == "jde-small-hcf" and jde_arch_of(str(path)) == "jde-small-hc"
    from amot_cli.commands.train_cmd import train  # the CLI lists the architectures without torch
    from export.arch import arch_names

    assert tuple(next(p for p in train.params if p.name == "arch").type.choices) == arch_names()


def test_hm_context_rows_follow_the_class_names() -> None:
    from export.jde_small import build
    from export.train import transfer_hm

    src, dst = build("jde-small-hc", 5), build("jde-small-hc", 3)
    torch.nn.init.normal_(src.hm_context[2].weight)
    copied = transfer_hm(dst, src.state_dict(), list(DEFAULT_CLASSES), ("bus", "tricycle", "car"))
    assert copied == ["bus", "car"]
    w_src, w_dst = src.hm_context[2].weight.detach(), dst.hm_context[2].weight.detach()
    assert torch.equal(w_dst[0], w_src[4]) and torch.equal(w_dst[2], w_src[1])
    assert not w_dst[1].any()  # tricycle: the source lacks it, it keeps its zero start
    assert torch.equal(dst.hm_context[0].weight, src.hm_context[0].weight)
    plain_src, from_plain = build("jde-small", 5), build("jde-small-hc", 5)
    before = from_plain.hm_context[0].weight.detach().clone()
    transfer_hm(from_plain, plain_src.state_dict(), list(DEFAULT_CLASSES), DEFAULT_CLASSES)
    assert torch.equal(from_plain.hm_context[0].weight, before) and not from_plain.hm_context[2].weight.any()
