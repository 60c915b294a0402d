"""export.quantize.check_scales: an int8 model whose Q/DQ scales are not finite and positive is
refused with a message naming the tensor."""
from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime.quantization")

from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from amot_cli.errors import AmotError  # noqa: E402
from export.quantize import check_scales  # noqa: E402


def _qdq_model(scale: float) -> onnx.ModelProto:
    inits = [numpy_helper.from_array(np.array(scale, np.float32), "s"),
             numpy_helper.from_array(np.array(0, np.uint8), "zp")]
    nodes = [helper.make_node("QuantizeLinear", ["x", "s", "zp"], ["xq"]),
             helper.make_node("DequantizeLinear", ["xq", "s", "zp"], ["y"])]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [4])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [4])], inits)
    return helper.make_model(graph)


def test_finite_scales_pass() -> None:
    check_scales(_qdq_model(0.02))


@pytest.mark.parametrize("scale", [float("inf"), float("nan"), 0.0])
def test_unusable_scales_are_named(scale: float) -> None:
    with pytest.raises(AmotError, match=r"unusable scales for x\b"):
        check_scales(_qdq_model(scale))


@pytest.mark.parametrize("name", ["amot-synth-s-int8.onnx", "amot-coco-nanodet-int8.onnx"])
def test_bundled_int8_weights_are_7_bit(name: str) -> None:
    """Every int8 weight of the bundled int8 models lies in [-64, 64] (``reduce_range``): with
    full-range weights onnxruntime's AVX2 U8S8 kernels saturate on CPUs without VNNI (measured:
    truck AP50 0.89 -> 0.58 on an AMD Zen 3)."""
    from pathlib import Path

    model = onnx.load(str(Path(__file__).resolve().parents[1] / "models" / name))
    weights = [numpy_helper.to_array(t) for t in model.graph.initializer if t.data_type == TensorProto.INT8]
    assert len(weights) > 10
    assert max(int(np.abs(w.astype(np.int32)).max()) for w in weights) <= 64


def test_cli_refuses_a_broken_or_non_contract_file_in_one_line(tmp_path, capsys) -> None:
    """``python -m export.quantize``: a file that is not ONNX, and an ONNX file without the
    contract metadata, each give one line on stderr and exit 1, before any frame is rendered,
    and nothing is written."""
    from export.quantize import main

    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model")
    plain = tmp_path / "plain.onnx"
    onnx.save_model(_qdq_model(0.02), str(plain))
    for src in (garbage, plain):
        out = tmp_path / "out-int8.onnx"
        assert main([str(src), str(out)]) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"error: {src}") and err.count("\n") == 1 and "Traceback" not in err
        assert not out.exists()
