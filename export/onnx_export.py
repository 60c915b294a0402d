"""Export any FairMOT-style JDE torch model to a self-describing contract ONNX model.

The exported graph has one input ``images`` [1, 3, H, W] (dynamic H, W) and outputs ``hm``
(after a sigmoid when ``meta.hm_sigmoid``), ``wh``, ``reg`` and ``id`` (raw; the runtime
L2-normalises), all NCHW at stride ``meta.stride``. The SPEC's ``amot.*`` metadata is stored
in ``metadata_props``. The legacy TorchScript exporter is used (``dynamo=False``) because
custom ``symbolic()`` functions such as :mod:`export.dcn`'s ``DeformConv`` live there.
"""
from __future__ import annotations

import os
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from torch import Tensor, nn

from amot_cli.detect.model_meta import REQUIRED_OUTPUTS, ModelMeta
from amot_cli.errors import AmotError

INPUT_NAME = "images"


@dataclass
class ExportReport:
    """What :func:`export_onnx` produced and how well onnxruntime reproduces torch."""

    path: Path
    opset: int
    sample_hw: tuple[int, int]
    output_shapes: dict[str, tuple[int, ...]]
    max_abs_diff: dict[str, float]  # per head, onnxruntime vs torch on one random input
    export_seconds: float
    op_counts: dict[str, int] = field(default_factory=dict)

    @property
    def worst_diff(self) -> float:
        return max(self.max_abs_diff.values()) if self.max_abs_diff else float("nan")

    def summary(self) -> str:
        diffs = ", ".join(f"{k} {v:.2e}" for k, v in self.max_abs_diff.items())
        return (f"{self.path} (opset {self.opset}, {sum(self.op_counts.values())} nodes, "
                f"export {self.export_seconds:.1f} s); onnxruntime vs torch max |diff| "
                f"at {self.sample_hw[0]}x{self.sample_hw[1]}: {diffs}")


def heads_from_output(out: Any) -> dict[str, Tensor]:
    """Normalise a JDE forward's result to {hm, wh, reg, id}.

    Accepts a dict, FairMOT's ``[dict]``, or a tuple/list of four tensors in the order
    hm, wh, reg, id.
    """
    if isinstance(out, (list, tuple)) and len(out) == 1 and isinstance(out[0], Mapping):
        out = out[0]
    if isinstance(out, Mapping):
        missing = [k for k in REQUIRED_OUTPUTS if k not in out]
        if missing:
            raise AmotError(f"model output has no {', '.join(missing)} head(s); "
                            f"it returned {sorted(out)}")
        return {k: out[k] for k in REQUIRED_OUTPUTS}
    if isinstance(out, (list, tuple)) and len(out) == len(REQUIRED_OUTPUTS):
        return dict(zip(REQUIRED_OUTPUTS, out))
    raise AmotError("model must return a dict or a 4-tuple of hm, wh, reg, id tensors")


class ContractWrapper(nn.Module):
    """[1, 3, H, W] -> (hm, wh, reg, id) with the sigmoid on ``hm`` when asked."""

    def __init__(self, model: nn.Module, sigmoid_hm: bool) -> None:
        super().__init__()
        self.model = model
        self.sigmoid_hm = sigmoid_hm

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        heads = heads_from_output(self.model(images))
        hm = torch.sigmoid(heads["hm"]) if self.sigmoid_hm else heads["hm"]
        return hm, heads["wh"], heads["reg"], heads["id"]


def check_meta(meta: ModelMeta, shapes: Mapping[str, Sequence[int]],
               input_hw: tuple[int, int]) -> None:
    """Raise AmotError where the model's output shapes contradict ``meta``."""
    problems = []
    if shapes["hm"][1] != len(meta.classes):
        problems.append(f"hm has {shapes['hm'][1]} channels but {len(meta.classes)} class "
                        f"names were given")
    want_wh = 2 if meta.wh_format == "wh" else 4
    if shapes["wh"][1] != want_wh:
        problems.append(f"wh has {shapes['wh'][1]} channels; wh_format "
                        f"'{meta.wh_format}' needs {want_wh}")
    if shapes["reg"][1] != 2:
        problems.append(f"reg has {shapes['reg'][1]} channels, not 2")
    if shapes["id"][1] != meta.reid_dim:
        problems.append(f"id has {shapes['id'][1]} channels but reid_dim is {meta.reid_dim}")
    for name, shape in shapes.items():
        if tuple(shape[2:]) != (input_hw[0] // meta.stride, input_hw[1] // meta.stride):
            problems.append(f"{name} is {tuple(shape[2:])} for a {input_hw} input; "
                            f"stride {meta.stride} expects "
                            f"{(input_hw[0] // meta.stride, input_hw[1] // meta.stride)}")
    if problems:
        raise AmotError("model does not match its metadata: " + "; ".join(problems))


def _run_torch(wrapper: nn.Module, x: Tensor,
               names: Sequence[str] = REQUIRED_OUTPUTS) -> dict[str, np.ndarray]:
    with torch.no_grad():
        outs = wrapper(x)
    return {k: v.detach().cpu().numpy() for k, v in zip(names, outs)}


def verify_onnx(path: str | Path, wrapper: nn.Module, x: Tensor,
                names: Sequence[str] = REQUIRED_OUTPUTS) -> dict[str, float]:
    """Max |onnxruntime - torch| per output for input ``x`` [1, 3, H, W]; ``wrapper``
    returns the outputs in the order of ``names``."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = dict(zip([o.name for o in sess.get_outputs()],
                   sess.run(None, {INPUT_NAME: x.numpy()})))
    want = _run_torch(wrapper, x, names)
    return {k: float(np.abs(got[k].astype(np.float64) - want[k]).max()) for k in want}


def set_metadata(model: onnx.ModelProto, props: Mapping[str, str]) -> None:
    """Replace ``metadata_props`` entries of ``model`` with ``props`` (others kept)."""
    keep = [p for p in model.metadata_props if p.key not in props]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(value)


def save_atomic(model: onnx.ModelProto, out_path: str | Path) -> Path:
    """Write ``model`` to a temporary name beside ``out_path``, then rename over it."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        onnx.save_model(model, str(tmp))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def trace_to_onnx(wrapper: nn.Module, x: Tensor, out_path: str | Path, output_names: Sequence[str],
                  props: Mapping[str, str], opset: int = 19,
                  dynamic_outputs: Mapping[str, Mapping[int, str]] | None = None
                  ) -> tuple[Path, float, dict[str, int]]:
    """Trace ``wrapper`` on ``x`` [1, 3, H, W] to ``out_path`` with input ``images`` (H, W
    dynamic), outputs ``output_names`` and ``props`` as ``metadata_props``; checked, written
    atomically. ``dynamic_outputs``: output name -> {axis: name}; by default axes 2 and 3 of
    every output are dynamic (NCHW maps). Returns (path, seconds, op counts)."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    raw = out.with_name(f".{out.name}.{os.getpid()}.raw")
    dyn: dict[str, Mapping[int, str]] = {INPUT_NAME: {2: "height", 3: "width"}}
    if dynamic_outputs is None:
        dyn.update({k: {2: "out_height", 3: "out_width"} for k in output_names})
    else:
        dyn.update(dynamic_outputs)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # legacy-exporter deprecation + tracer chatter
            torch.onnx.export(wrapper, (x,), str(raw), dynamo=False, opset_version=opset,
                              input_names=[INPUT_NAME], output_names=list(output_names),
                              dynamic_axes=dyn, do_constant_folding=True,
                              external_data=False)
        proto = onnx.load_model(str(raw))
    finally:
        raw.unlink(missing_ok=True)
    proto.producer_name = "amot export"
    set_metadata(proto, props)
    onnx.checker.check_model(proto)
    save_atomic(proto, out)
    ops: dict[str, int] = {}
    for node in proto.graph.node:
        ops[node.op_type] = ops.get(node.op_type, 0) + 1
    return out, time.perf_counter() - t0, ops


def export_onnx(model: nn.Module, out_path: str | Path, meta: ModelMeta, opset: int = 19,
                sample_hw: tuple[int, int] | None = None, hm_is_logits: bool = True,
                verify: bool = True, seed: int = 0) -> ExportReport:
    """Export a JDE ``model`` to ``out_path`` with the contract's names and metadata.

    Args:
        model: torch module, [1, 3, H, W] -> dict (or FairMOT's [dict], or a tuple in the
            order hm, wh, reg, id) of NCHW maps at stride ``meta.stride``.
        out_path: destination ``.onnx`` (written atomically).
        meta: contract metadata; its classes / wh_format / reid_dim / stride are checked
            against the model's actual output shapes.
        opset: ONNX opset (>= 19, needed for ``DeformConv``).
        sample_hw: (H, W) of the tracing and verification input; default ``meta.input_hw``.
            H and W stay dynamic in the exported graph either way.
        hm_is_logits: the model's ``hm`` is pre-sigmoid; with ``meta.hm_sigmoid`` the graph
            then applies the sigmoid.
        verify: run onnxruntime and torch on one uniform [0, 1) random input and report the
            max absolute difference per head.

    Returns:
        :class:`ExportReport`.
    """
    if opset < 19:
        raise AmotError(f"opset {opset} is too old: DeformConv needs opset >= 19")
    model = model.eval()
    wrapper = ContractWrapper(model, sigmoid_hm=meta.hm_sigmoid and hm_is_logits).eval()
    hw = tuple(sample_hw or meta.input_hw)
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, hw[0], hw[1], generator=gen)
    ref = _run_torch(wrapper, x)
    check_meta(meta, {k: v.shape for k, v in ref.items()}, (hw[0], hw[1]))

    out, seconds, ops = trace_to_onnx(wrapper, x, out_path, REQUIRED_OUTPUTS, meta.to_props(), opset)
    diffs = verify_onnx(out, wrapper, x) if verify else {}
    return ExportReport(path=out, opset=opset, sample_hw=(hw[0], hw[1]),
                        output_shapes={k: tuple(v.shape) for k, v in ref.items()},
                        max_abs_diff=diffs, export_seconds=seconds, op_counts=ops)
