"""export.fuse_heads: sibling float convs become one Conv + Split with the same outputs; the hm
bias stays editable by export.calibrate_hm; the bundled int8 file is fused."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from export.calibrate_hm import HM_BIAS  # noqa: E402
from export.fuse_heads import fuse_sibling_convs, main  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _heads_model() -> onnx.ModelProto:
    """x (1, 8, 6, 10) -> Relu -> three 1x1 convs (hm 3 ch with HM_BIAS, wh 2, id 4) + a 3x3 conv
    (other attributes: not a sibling) + hm -> Sigmoid."""
    rng = np.random.default_rng(0)
    inits, nodes = [], [helper.make_node("Relu", ["x"], ["feat"])]
    for name, ch, k in (("hm", 3, 1), ("wh", 2, 1), ("id", 4, 1), ("ctx", 3, 3)):
        bias = HM_BIAS if name == "hm" else f"{name}.bias"
        inits += [numpy_helper.from_array(rng.normal(size=(ch, 8, k, k)).astype(np.float32), f"{name}.weight"),
                  numpy_helper.from_array(rng.normal(size=ch).astype(np.float32), bias)]
        nodes.append(helper.make_node("Conv", ["feat", f"{name}.weight", bias],
                                      [f"{name}_logits" if name == "hm" else name], name=f"/{name}/Conv",
                                      kernel_shape=[k, k], pads=[k // 2] * 4))
    nodes.append(helper.make_node("Sigmoid", ["hm_logits"], ["hm"]))
    outs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, ch, 6, 10])
            for n, ch in (("hm", 3), ("wh", 2), ("id", 4), ("ctx", 3))]
    graph = helper.make_graph(nodes, "heads", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 8, 6, 10])],
                              outs, inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def _run(model: onnx.ModelProto, x: np.ndarray) -> dict[str, np.ndarray]:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"x": x})))


def test_sibling_convs_fuse_into_one_conv_with_the_same_outputs() -> None:
    model = _heads_model()
    x = np.random.default_rng(1).normal(size=(1, 8, 6, 10)).astype(np.float32)
    before = _run(model, x)
    assert fuse_sibling_convs(model) == 1
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    assert len(convs) == 2   # the three 1x1 siblings in one; the 3x3 conv alone
    fused = next(c for c in convs if c.name != "/ctx/Conv")
    assert numpy_helper.to_array(next(i for i in model.graph.initializer if i.name == fused.input[1])).shape == (9, 8, 1, 1)
    after = _run(model, x)
    for name in before:
        np.testing.assert_allclose(after[name], before[name], rtol=1e-6, atol=1e-6)
    assert fuse_sibling_convs(model) == 0   # nothing left to fuse


def test_the_hm_bias_stays_one_editable_value_per_class() -> None:
    """export.calibrate_hm shifts HM_BIAS (shape (C,)); after fusing, the same shift moves the
    hm logits as it did before."""
    x = np.random.default_rng(2).normal(size=(1, 8, 6, 10)).astype(np.float32)
    plain, fused = _heads_model(), _heads_model()
    fuse_sibling_convs(fused)
    for m in (plain, fused):
        init = next(i for i in m.graph.initializer if i.name == HM_BIAS)
        bias = numpy_helper.to_array(init).copy()
        assert bias.shape == (3,)
        bias[1] += 0.5
        init.CopyFrom(numpy_helper.from_array(bias, HM_BIAS))
    np.testing.assert_allclose(_run(fused, x)["hm"], _run(plain, x)["hm"], rtol=1e-6, atol=1e-6)


def test_bundled_int8_file_is_fused_and_says_so() -> None:
    model = onnx.load(str(REPO / "models" / "amot-synth-s-int8.onnx"))
    source = {p.key: p.value for p in model.metadata_props}["amot.source"]
    assert "float head convs fused" in source
    assert fuse_sibling_convs(model) == 0
    split = next(n for n in model.graph.node if n.op_type == "Split")
    assert set(split.output) >= {"wh", "reg"}   # the id conv is int8 since 2026-12-25


def test_cli_one_line_error_for_a_file_that_is_not_onnx(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "x.onnx"
    bad.write_text("not a model\n")
    assert main([str(bad), str(tmp_path / "out.onnx")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"fuse_heads: error: {bad}: not a readable ONNX file")
    assert not (tmp_path / "out.onnx").exists()
