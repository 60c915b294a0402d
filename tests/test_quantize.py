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
