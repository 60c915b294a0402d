"""Shared pytest fixtures: a tiny contract ONNX model (SPEC "The ONNX model contract").

:func:`make_contract_model` builds it with the ``onnx`` helper API: input ``images``
[1, 3, H, W] (dynamic H, W) -> AveragePool 4x4/4 -> ``hm`` (sigmoid of channels 0..C-1, C <= 3),
``wh`` and ``reg`` (slices of the pooled map), ``id`` (1x1 Conv to ``reid_dim`` channels), all at
stride 4, with ``metadata_props`` from :meth:`ModelMeta.to_props`. ``int8=True`` adds a
QuantizeLinear/DequantizeLinear pair on the input so it looks like a QDQ-quantised model.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def make_contract_model(path: str | Path, classes: tuple[str, ...] = ("pedestrian", "car"),
                        input_hw: tuple[int, int] = (64, 96), reid_dim: int = 8, int8: bool = False,
                        with_meta: bool = True, opset: int = 17, source: str = "tests") -> Path:
    """Write a tiny contract model to ``path`` and return it (needs ``onnx``)."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    from amot_cli.detect.model_meta import ModelMeta

    c = len(classes)
    assert 1 <= c <= 3, "the toy model slices hm from the 3 pooled input channels"
    rng = np.random.default_rng(0)
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([1], np.int64), "s1"),
        numpy_helper.from_array(np.array([2], np.int64), "s2"),
        numpy_helper.from_array(np.array([3], np.int64), "s3"),
        numpy_helper.from_array(np.array([c], np.int64), "sc"),
        numpy_helper.from_array(np.array([1], np.int64), "axis1"),
        numpy_helper.from_array(rng.normal(size=(reid_dim, 3, 1, 1)).astype(np.float32), "id_w"),
    ]
    nodes = []
    src = "images"
    if int8:
        inits += [numpy_helper.from_array(np.array(1.0 / 127, np.float32), "q_scale"),
                  numpy_helper.from_array(np.array(0, np.int8), "q_zero")]
        nodes += [helper.make_node("QuantizeLinear", ["images", "q_scale", "q_zero"], ["q"]),
                  helper.make_node("DequantizeLinear", ["q", "q_scale", "q_zero"], ["dq"])]
        src = "dq"
    nodes += [
        helper.make_node("AveragePool", [src], ["pool"], kernel_shape=[4, 4], strides=[4, 4]),
        helper.make_node("Slice", ["pool", "s0", "sc", "axis1"], ["hm_logit"]),
        helper.make_node("Sigmoid", ["hm_logit"], ["hm"]),
        helper.make_node("Slice", ["pool", "s0", "s2", "axis1"], ["wh"]),
        helper.make_node("Slice", ["pool", "s1", "s3", "axis1"], ["reg"]),
        helper.make_node("Conv", ["pool", "id_w"], ["id"]),
    ]
    fm = ["N", c, "h", "w"]
    graph = helper.make_graph(
        nodes, "amot_toy",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info("hm", TensorProto.FLOAT, fm),
         helper.make_tensor_value_info("wh", TensorProto.FLOAT, ["N", 2, "h", "w"]),
         helper.make_tensor_value_info("reg", TensorProto.FLOAT, ["N", 2, "h", "w"]),
         helper.make_tensor_value_info("id", TensorProto.FLOAT, ["N", reid_dim, "h", "w"])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 9
    if with_meta:
        props = ModelMeta(input_hw=input_hw, classes=tuple(classes), reid_dim=reid_dim,
                          source=source).to_props()
        helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


@pytest.fixture(scope="session")
def contract_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny float contract model (classes pedestrian, car; 64x96; reid_dim 8)."""
    return make_contract_model(tmp_path_factory.mktemp("models") / "toy.onnx")


@pytest.fixture(scope="session")
def contract_model_int8(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same toy model with a QuantizeLinear/DequantizeLinear pair (reads as int8)."""
    return make_contract_model(tmp_path_factory.mktemp("models") / "toy-int8.onnx", int8=True)


def run_amot(args: list[str]) -> int:
    """Run ``amot ARGS`` in-process through the real entry point; returns the exit code."""
    from amot_cli.cli import main

    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def communicate_or_dump(proc, timeout_s: float) -> tuple[str, str]:
    """``proc.communicate(timeout=timeout_s)``; if the process hangs instead, SIGABRT makes its
    faulthandler (started by ``PYTHONFAULTHANDLER=1`` in its environment) print every thread's
    stack, and the test fails with that dump: a rare hang leaves its cause in the CI log."""
    import signal
    import subprocess

    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        raise AssertionError(f"the process hung for {timeout_s:.0f} s; its threads:\n{err}") from None
