"""export.static_resize: a nearest Resize sized from another tensor's shape gets constant scales
where the factor is an integer at two input sizes, with bit-identical outputs; the bundled files
upsample by constant scales, keep their image conv float and their id map int8."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from export.static_resize import main, make_upsampling_static, prune_dead_nodes  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"


def _fpn_model(kernel: int = 2, pad: int = 0) -> onnx.ModelProto:
    """images (1, 3, H, W) -> conv (stride 2, kernel ``kernel``) -> nearest Resize to the size of
    ``images`` (Shape -> Slice -> Concat, as the tracer writes ``F.interpolate(size=...)``) ->
    + images. With kernel 2 and no padding the factor is exactly 2 for every even size."""
    w = np.random.default_rng(0).normal(size=(3, 3, kernel, kernel)).astype(np.float32)
    inits = [numpy_helper.from_array(w, "w"),
             numpy_helper.from_array(np.array([0], np.int64), "zero"),
             numpy_helper.from_array(np.array([2], np.int64), "two"),
             numpy_helper.from_array(np.array([4], np.int64), "four")]
    nodes = [helper.make_node("Conv", ["images", "w"], ["low"], name="/down/Conv", kernel_shape=[kernel] * 2,
                              strides=[2, 2], pads=[pad] * 4),
             helper.make_node("Shape", ["low"], ["low_shape"]),
             helper.make_node("Slice", ["low_shape", "zero", "two"], ["nc"]),
             helper.make_node("Shape", ["images"], ["img_shape"]),
             helper.make_node("Slice", ["img_shape", "two", "four"], ["hw"]),
             helper.make_node("Concat", ["nc", "hw"], ["sizes"], axis=0),
             helper.make_node("Resize", ["low", "", "", "sizes"], ["up"], name="/up/Resize", mode="nearest",
                              coordinate_transformation_mode="asymmetric", nearest_mode="floor"),
             helper.make_node("Add", ["up", "images"], ["out"])]
    graph = helper.make_graph(nodes, "fpn", [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, "H", "W"])],
                              [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 3, "H", "W"])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def _run(model: onnx.ModelProto, hw: tuple[int, int]) -> np.ndarray:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).random((1, 3, *hw), dtype=np.float32)
    return sess.run(None, {"images": x})[0]


def test_a_computed_size_becomes_constant_scales_with_the_same_outputs() -> None:
    model = _fpn_model()
    before = {hw: _run(model, hw) for hw in ((64, 96), (96, 160))}
    assert make_upsampling_static(model, (64, 96)) == 1
    resize = next(n for n in model.graph.node if n.op_type == "Resize")
    scales = next(i for i in model.graph.initializer if i.name == resize.input[2])
    assert len(resize.input) == 3 and numpy_helper.to_array(scales).tolist() == [1.0, 1.0, 2.0, 2.0]
    assert not {"Shape", "Slice", "Concat"} & {n.op_type for n in model.graph.node}   # pruned
    for hw, out in before.items():   # also at a size it was not checked at
        assert np.array_equal(_run(model, hw), out)


def test_a_factor_that_is_not_an_integer_is_left_alone() -> None:
    # kernel 3, no padding: the low map is (H - 1) // 2, so the factor to H is not an integer
    model = _fpn_model(kernel=3)
    assert make_upsampling_static(model, (64, 96)) == 0
    assert any(n.op_type == "Shape" for n in model.graph.node)


def test_prune_keeps_what_the_outputs_need() -> None:
    model = _fpn_model()
    model.graph.node.append(helper.make_node("Relu", ["images"], ["unused"]))
    assert prune_dead_nodes(model) == 1 and len(model.graph.node) == 8


def test_cli_sets_the_input_and_refuses_a_bad_one(tmp_path, capsys) -> None:
    src = MODELS / "amot-synth-s.onnx"
    assert main([str(src), str(tmp_path / "a.onnx"), "--input", "672x384"]) == 0
    props = {p.key: p.value for p in onnx.load(str(tmp_path / "a.onnx")).metadata_props}
    assert props["amot.input_size"] == "384x672"
    assert main([str(src), str(tmp_path / "b.onnx"), "--input", "700x400"]) == 1
    assert "multiples of 32" in capsys.readouterr().err and not (tmp_path / "b.onnx").exists()
    assert main([str(tmp_path / "missing.onnx"), str(tmp_path / "c.onnx")]) == 1


@pytest.mark.parametrize("name", ["amot-synth-s.onnx", "amot-synth-s-int8.onnx"])
def test_bundled_files_upsample_by_constant_scales(name: str) -> None:
    model = onnx.load(str(MODELS / name))
    inits = {i.name for i in model.graph.initializer}
    resizes = [n for n in model.graph.node if n.op_type == "Resize"]
    assert len(resizes) == 3 and all(len(n.input) == 3 and n.input[2] in inits for n in resizes)
    assert not any(n.op_type == "Shape" for n in model.graph.node)


def test_bundled_int8_keeps_the_image_conv_float_and_quantizes_the_id_map() -> None:
    model = onnx.load(str(MODELS / "amot-synth-s-int8.onnx"))
    producer = {o: n for n in model.graph.node for o in n.output}
    stem = next(n for n in model.graph.node if n.op_type == "Conv" and n.input[0] == "images")
    assert stem.input[1] not in producer   # a float initializer, not a DequantizeLinear output
    dq = producer["id"]   # the id conv's output, quantized to uint8 and back
    q = producer[dq.input[0]]
    conv = producer[q.input[0]]
    assert (dq.op_type, q.op_type, conv.op_type) == ("DequantizeLinear", "QuantizeLinear", "Conv")
    assert producer[conv.input[1]].op_type == "DequantizeLinear"   # int8 weights
