"""Static int8 quantization (QDQ, per-channel) of a contract ONNX model with onnxruntime.

    python -m export.quantize models/amot-synth-s.onnx models/amot-synth-s-int8.onnx

(re)quantizes a float contract file on ``amot synth`` calibration frames, the same frames as
``export.make_default`` (:func:`synth_calibration_frames`).

Calibration frames go through the runtime's own pre-processing
(:func:`amot_cli.detect.preprocess.preprocess`), so activation ranges are those the
tracker will see. Ops onnxruntime cannot quantize (e.g. ``DeformConv``) stay float between
DequantizeLinear/QuantizeLinear pairs. The contract metadata is copied into the int8 file,
with ``amot.source`` noting the quantization.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnx.numpy_helper
from google.protobuf.message import DecodeError
from numpy.typing import NDArray
from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat,
                                      QuantType, quantize_static)

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.preprocess import preprocess
from amot_cli.errors import AmotError
from export.fuse_heads import NOTE as FUSED_NOTE
from export.fuse_heads import fuse_sibling_convs
from export.onnx_export import INPUT_NAME, save_atomic, set_metadata
from export.static_resize import NOTE as STATIC_NOTE
from export.static_resize import make_upsampling_static

# Outputs kept float by default, per head family: the class scores decide which detections
# exist and are sensitive to int8 rounding. A CenterNet head's box size and offset too: one
# per-tensor uint8 range spans the smallest pedestrian and the largest bus (in cells), so int8
# rounding loosened the small boxes, and buses larger than any in the calibration frames were
# clipped. Measured on amot-synth-s (stage 10, `hard` 3000, 4 x 40 frames;
# benchmarks/detection_ap.py): pedestrian AP75 0.727 with int8 wh/reg, 0.777 with them float
# (fp32 model 0.775), bus 0.755 / 0.878 (0.875); AP50 unchanged; network time x1.04.
# A CenterNet `id` map is int8 since 2026-12-25: measured on amot-synth-s (stage 11 at 736x416,
# benchmarks/reid.py, `hard` 8000 and `uav` 7000, 3 x 80 frames each) self-localisation and
# identity accuracy at gaps 1 and 3 moved by at most 0.001, and the network took x0.90-0.91 of
# the time with it float (benchmarks/net_latency.py, interleaved; benchmarks/results/input_736/);
# tracking on the fixed split: 52 ID switches against 50 with it float. GFL (NanoDet) keeps its
# training-free appearance map float: its pooling arithmetic is not a conv output.
FP32_HEADS: dict[str, tuple[str, ...]] = {"centernet": ("hm", "wh", "reg"), "gfl": ("cls", "id"),
                                          "yolo": ("id",)}
# Convs that read the network's input image stay float, per head family: a 3-channel int8 conv
# is a poor fit for onnxruntime's int8 kernels. Measured on amot-synth-s at 736x416: the int8
# stem took 9-10 % of the network's kernel time (benchmarks/net_profile.py), and with it float the
# network took x0.94-0.95 of the time (two interleaved runs). Not measured on the NanoDet
# conversion, which keeps its int8 stem.
FLOAT_IMAGE_CONVS: dict[str, bool] = {"centernet": True, "gfl": False, "yolo": False}
DEFAULT_FP32_HEADS: tuple[str, ...] = FP32_HEADS["centernet"]
# The ops that get int8 inputs: the compute ops and the layout ops between them. Measured on the
# NanoDet conversion: also quantizing the shape arithmetic of the traced graph (Slice, Reshape,
# Transpose, Pad, Sigmoid, Div ...) dropped its top scores from 0.83 to 0.2; this set keeps
# them within 0.08.
QUANTIZED_OPS: tuple[str, ...] = ("Conv", "MatMul", "Gemm", "Add", "Relu", "LeakyRelu", "MaxPool",
                                  "Resize", "Concat")


@dataclass(frozen=True)
class QuantReport:
    """Result of :func:`quantize_int8`."""

    path: Path
    calib_frames: int
    calib_hw: tuple[int, int]
    excluded_nodes: tuple[str, ...]
    fp32_bytes: int
    int8_bytes: int

    def summary(self) -> str:
        return (f"int8: {self.path} ({self.int8_bytes / 1e6:.2f} MB, fp32 {self.fp32_bytes / 1e6:.2f} MB), "
                f"{self.calib_frames} calibration frames, float nodes: {', '.join(self.excluded_nodes) or 'none'}")


class FrameCalibrationReader(CalibrationDataReader):
    """Feeds BGR uint8 frames, pre-processed exactly as the runtime does, one per call."""

    def __init__(self, frames: Sequence[NDArray[np.uint8]], meta: ModelMeta) -> None:
        self._frames = list(frames)
        self._meta = meta
        self._it: Iterator[NDArray[np.uint8]] = iter(self._frames)

    def get_next(self) -> dict[str, NDArray[np.float32]] | None:
        frame = next(self._it, None)
        if frame is None:
            return None
        x, _ = preprocess(frame, self._meta)
        return {INPUT_NAME: x}

    def rewind(self) -> None:
        self._it = iter(self._frames)


def head_nodes(model: onnx.ModelProto, heads: Sequence[str]) -> list[str]:
    """Names of the nodes between each output ``heads[i]`` and the last ``Conv`` on every path
    into it (those convs included): a CenterNet head's conv + sigmoid, a GFL model's per-level
    head convs with their reshapes and the concatenation, a training-free appearance map's
    pooling arithmetic all the way back to the input."""
    producer = {out: node for node in model.graph.node for out in node.output}
    outputs = {o.name for o in model.graph.output}
    names: list[str] = []
    seen: set[str] = set()
    for head in heads:
        if head not in outputs:
            raise AmotError(f"model has no output named {head!r} to keep in float")
        stack = [producer[head]] if head in producer else []
        while stack:
            node = stack.pop()
            if node.name in seen:
                continue
            seen.add(node.name)
            names.append(node.name)
            if node.op_type != "Conv":
                stack.extend(producer[i] for i in node.input if i in producer)
    return names


def _name_nodes(model: onnx.ModelProto) -> None:
    """Give unnamed nodes unique names (exclusion lists address nodes by name)."""
    seen = {n.name for n in model.graph.node if n.name}
    for i, node in enumerate(model.graph.node):
        if not node.name:
            name = f"{node.op_type}_{i}"
            while name in seen:
                name += "_"
            node.name = name
            seen.add(name)


def _fold_constants(src: Path, dst: Path) -> Path:
    """onnxruntime's basic graph optimisations (constant folding, redundant-node removal) into
    ``dst``. Graphs traced from other frameworks compute pads and shapes with small constant
    subgraphs (``ConstantOfShape``, ``Slice``, ``Concat`` of constants); quantizing those
    activations breaks the model (measured: the NanoDet conversion's top scores fell from 0.83
    to 0.19), folding them first leaves only real activations to calibrate."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    opts.optimized_model_filepath = str(dst)
    opts.log_severity_level = 3
    ort.InferenceSession(str(src), opts, providers=["CPUExecutionProvider"])
    return dst


def _shape_preprocess(src: Path, dst: Path) -> Path:
    """onnxruntime's ``quant_pre_process`` (optimisation + shape inference) into ``dst``;
    falls back to ONNX shape inference only, then to ``src``, if it fails."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    # Symbolic shape inference cannot resolve these dynamic-size graphs (Resize, DeformConv) and,
    # when it gives up, dumps sym_shape_infer_temp.onnx + a .data file into the working
    # directory; ONNX's own shape inference is enough for quantization.
    try:
        quant_pre_process(str(src), str(dst), skip_symbolic_shape=True)
        return dst
    except Exception:  # noqa: BLE001 - best-effort step; quantization works without it
        return src


def check_scales(model: onnx.ModelProto) -> None:
    """AmotError naming the tensors whose (De)QuantizeLinear scale is not a finite positive
    number (an infinite calibration range that reached a quantized op would make them NaN)."""
    inits = {i.name: i for i in model.graph.initializer}
    bad = []
    for node in model.graph.node:
        if node.op_type in ("QuantizeLinear", "DequantizeLinear") and node.input[1] in inits:
            scale = onnx.numpy_helper.to_array(inits[node.input[1]])
            if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
                bad.append(node.input[0])
    if bad:
        raise AmotError(f"int8 quantization produced unusable scales for {', '.join(sorted(set(bad))[:5])}"
                        " (an infinite or empty calibration range): keep those ops float")


def quantize_int8(fp32_path: str | Path, out_path: str | Path,
                  calib_images: Sequence[NDArray[np.uint8]], *,
                  fp32_heads: Sequence[str] | None = None, float_image_convs: bool | None = None,
                  per_channel: bool = True,
                  calib_hw: tuple[int, int] | None = None, shape_preprocess: bool = True,
                  method: CalibrationMethod = CalibrationMethod.MinMax,
                  activation_type: QuantType = QuantType.QUInt8,
                  op_types: Sequence[str] = QUANTIZED_OPS, reduce_range: bool = True) -> QuantReport:
    """Quantize a contract model to int8 weights and activations (QDQ, per-channel).

    Args:
        fp32_path: float contract ONNX model (its ``amot.*`` metadata is required).
        out_path: destination int8 model (written atomically).
        calib_images: BGR uint8 frames [H, W, 3] of any size, letterboxed as at runtime.
        fp32_heads: outputs kept float back to their last convs (see :func:`head_nodes`);
            default :data:`FP32_HEADS` of the model's head family (``id`` only if present);
            ``()`` quantizes all.
        float_image_convs: keep the convs that read the input image float; default
            :data:`FLOAT_IMAGE_CONVS` of the model's head family.
        per_channel: per-output-channel weight scales.
        calib_hw: letterbox size for calibration; default the model's ``amot.input_size``.
            (Smaller sizes calibrate faster; ranges barely depend on it.)
        shape_preprocess: run ``quant_pre_process`` first (shape inference, fusions).
        method: onnxruntime calibration method (MinMax by default).
        activation_type: QUInt8 (U8S8, the fast path of onnxruntime's x86 int8 kernels; measured
            here ~2.4x faster than S8S8 on the default model at 384x672) or QInt8.
        reduce_range: 7-bit weights. On x86 CPUs with AVX2 but without VNNI (e.g. AMD Zen 2/3,
            Intel before Ice Lake / Cascade Lake), onnxruntime's U8S8 kernels multiply with
            VPMADDUBSW, whose int16 pair sums saturate for full-range 8-bit weights; measured
            on an AMD EPYC (Zen 3, no VNNI) with 8-bit weights, the synthetic model's int8 AP50
            fell from 0.89 to 0.58 for trucks. 7-bit weights cannot saturate; onnxruntime's
            quantization guide suggests it for non-VNNI x86. Costs one bit of weight precision
            (no AP change measured on the bundled models).
    """
    if not calib_images:
        raise AmotError("int8 quantization needs at least one calibration frame")
    fp32_path, out_path = Path(fp32_path), Path(out_path)
    model = onnx.load_model(str(fp32_path))
    props = {p.key: p.value for p in model.metadata_props}
    meta = ModelMeta.from_props(props, where=str(fp32_path))
    if fp32_heads is None:
        present = {o.name for o in model.graph.output}
        fp32_heads = tuple(h for h in FP32_HEADS[meta.head] if h in present)
    if float_image_convs is None:
        float_image_convs = FLOAT_IMAGE_CONVS[meta.head]
    hw = tuple(calib_hw or meta.input_hw)
    calib_meta = dataclasses.replace(meta, input_hw=(hw[0], hw[1]))

    with tempfile.TemporaryDirectory(prefix="amot-quant-") as tmp:
        src = Path(tmp) / "named.onnx"
        _name_nodes(model)
        onnx.save_model(model, str(src))
        src = _fold_constants(src, Path(tmp) / "folded.onnx")
        if shape_preprocess:
            src = _shape_preprocess(src, Path(tmp) / "prep.onnx")
        prepared = onnx.load_model(str(src))
        _name_nodes(prepared)
        onnx.save_model(prepared, str(src))
        excluded = head_nodes(prepared, fp32_heads)
        if float_image_convs:
            excluded += [n.name for n in prepared.graph.node if n.op_type == "Conv" and n.input[0] == INPUT_NAME]
        q_path = Path(tmp) / "int8.onnx"
        # onnxruntime computes a range for every tensor, quantized or not; max-pool "SAME"
        # padding (Pad with -inf, TF.js graphs) gives an infinite one and a NumPy warning for a
        # tensor that is then left float. Silenced here; check_scales catches any that is used.
        with np.errstate(divide="ignore", invalid="ignore"):
            quantize_static(str(src), str(q_path), FrameCalibrationReader(calib_images, calib_meta),
                            quant_format=QuantFormat.QDQ, per_channel=per_channel,
                            activation_type=activation_type, weight_type=QuantType.QInt8,
                            nodes_to_exclude=excluded, calibrate_method=method, reduce_range=reduce_range,
                            op_types_to_quantize=list(op_types),
                            extra_options={"ActivationSymmetric": False,
                                           "WeightSymmetric": True})
        q_model = onnx.load_model(str(q_path))
        check_scales(q_model)
    fused = fuse_sibling_convs(q_model)   # the float head convs read one map: one pass over it
    try:   # verified: same outputs at two sizes, else the graph is left as it is
        static = make_upsampling_static(q_model, meta.input_hw)
    except ValueError:
        static = 0
    note = (f"int8 static QDQ ({'per-channel' if per_channel else 'per-tensor'}"
            f"{', 7-bit weights (reduce_range)' if reduce_range else ''}, "
            f"{len(calib_images)} calibration frames at {hw[0]}x{hw[1]}"
            + (f", {'/'.join(fp32_heads)} heads kept float" if fp32_heads else "")
            + (", the image convs kept float" if float_image_convs else "")
            + (f", {FUSED_NOTE}" if fused else "") + (f", {STATIC_NOTE}" if static else "") + ")")
    props["amot.source"] = f"{meta.source}; {note}" if meta.source else note
    set_metadata(q_model, props)
    save_atomic(q_model, out_path)
    return QuantReport(path=out_path, calib_frames=len(calib_images), calib_hw=(hw[0], hw[1]),
                       excluded_nodes=tuple(excluded), fp32_bytes=fp32_path.stat().st_size,
                       int8_bytes=out_path.stat().st_size)


def synth_calibration_frames(seed: int = 7, num_frames: int = 48) -> list[NDArray[np.uint8]]:
    """``num_frames`` BGR frames, a third each from ``amot synth`` presets uav / hard / easy
    (seeds ``seed``, ``seed + 1``, ``seed + 2``, every 7th frame): disjoint from the benchmarks'
    seeds (1000 and up) and the hm calibration's (500 / 600)."""
    from amot_cli.synth import render_frames

    per_preset = num_frames // 3
    return [f for k, preset in enumerate(("uav", "hard", "easy"))
            for f in render_frames(preset, seed=seed + k, num_frames=per_preset, stride=7)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("fp32", type=Path, help="float contract ONNX file")
    ap.add_argument("out", type=Path, help="int8 file to write")
    ap.add_argument("--calib-seed", type=int, default=7)
    ap.add_argument("--calib-frames", type=int, default=48)
    args = ap.parse_args(argv)
    if not args.fp32.is_file():
        ap.error(f"{args.fp32}: no such file")
    try:
        props = {p.key: p.value for p in onnx.load_model(str(args.fp32)).metadata_props}
        ModelMeta.from_props(props, where=str(args.fp32))   # a contract file, before rendering frames
        q = quantize_int8(args.fp32, args.out, synth_calibration_frames(args.calib_seed, args.calib_frames))
    except DecodeError as exc:
        print(f"error: {args.fp32}: not an ONNX model ({exc})", file=sys.stderr)
        return 1
    except AmotError as exc:   # not a contract file (the message names it)
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(q.summary())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
