"""``amot info [MODEL]``: a contract model's metadata, graph signature and the onnxruntime set-up."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

QUANT_OPS = ("QuantizeLinear", "DequantizeLinear", "QLinearConv", "QLinearMatMul", "ConvInteger",
             "MatMulInteger", "DynamicQuantizeLinear")


def _shape(dims: list[Any], stride: int | None = None) -> list[int | str]:
    """onnxruntime dims (int, or a symbolic name / None for a dynamic dim) -> JSON-friendly list.

    The exporter's or quantiser's own names for dynamic dims (``Sigmoidhm_dim_0``,
    ``out_height``) mean nothing to a user; a dynamic dim of an NCHW tensor is shown by its
    role in the contract: ``N`` (batch), ``H`` / ``W`` (input) or ``H/s`` / ``W/s`` (a stride-s
    output map); other dynamic dims as ``?``."""
    out: list[int | str] = []
    for k, d in enumerate(dims):
        if isinstance(d, int):
            out.append(d)
        elif k == 0:
            out.append("N")
        elif len(dims) == 4 and k >= 2:
            axis = "HW"[k - 2]
            out.append(axis if stride is None else f"{axis}/{stride}")
        else:
            out.append("?")
    return out


def _graph_facts(path: Path) -> dict[str, Any] | None:
    """Opset per domain and quantisation op counts, read from the file (no ``onnx`` needed:
    :mod:`amot_cli.detect.onnx_proto`); None if the file cannot be parsed."""
    from amot_cli.detect.onnx_proto import ProtoError, read_graph_facts

    try:
        facts = read_graph_facts(path)
    except (OSError, ProtoError):   # onnxruntime accepted the file; just skip the facts
        return None
    counts = {op: n for op, n in facts.op_counts.items() if op in QUANT_OPS}
    return {"opset": facts.opset, "quant_ops": counts, "nodes": facts.nodes}


def model_info(model: str | None) -> dict[str, Any]:
    """Everything ``amot info`` reports, as a JSON-serialisable dict (sizes in bytes)."""
    import onnxruntime as ort

    from amot_cli.detect.onnx_model import OnnxDetector, available_providers

    from amot_cli.detect.onnx_model import BUNDLED, DEFAULT_MODEL, model_dirs, resolve_model
    from amot_cli.errors import AmotError

    try:
        model = str(resolve_model(model))
    except AmotError as exc:
        raise AmotError(str(exc).replace("pass --model", "pass a MODEL path")) from None
    from amot_cli.detect.head_params import params_to_props
    from amot_cli.detect.model_meta import DROPPED

    det = OnnxDetector(model, threads=1)
    meta = det.meta
    facts = _graph_facts(det.path)
    info: dict[str, Any] = {
        "path": str(det.path.resolve()),
        "size_bytes": det.path.stat().st_size,
        "metadata": {
            "contract": meta.contract,
            "head": meta.head,
            "head_keys": params_to_props(meta.head_params, meta.head) if meta.head_params else {},
            "input_size": list(meta.input_hw),
            "stride": meta.stride,
            "id_stride": meta.appearance_stride if det.has_appearance else None,
            "appearance": det.has_appearance,
            "class_map": meta.class_map,
            "classes": [{"name": n, "visdrone_id": None if c == DROPPED else c}
                        for n, c in zip(meta.classes, meta.category_ids)],
            "hm_sigmoid": meta.hm_sigmoid,
            "wh_format": meta.wh_format,
            "channel_order": meta.channel_order,
            "input_scale": meta.input_scale,
            "input_mean": list(meta.input_mean),
            "input_std": list(meta.input_std),
            "pad_value": meta.pad_value,
            "reid_dim": meta.reid_dim,
            "source": meta.source,
            "other": dict(meta.extra),
        },
        "inputs": [{"name": i.name, "shape": _shape(i.shape), "type": i.type}
                   for i in det.session.get_inputs()],
        "outputs": [{"name": o.name, "shape": _shape(o.shape, meta.appearance_stride if o.name == "id"
                                                      else meta.stride), "type": o.type}
                    for o in det.session.get_outputs()],
        "opset": facts["opset"] if facts else None,
        "int8": bool(facts["quant_ops"].get("QuantizeLinear") or facts["quant_ops"].get("QLinearConv"))
        if facts else None,
        "quant_ops": facts["quant_ops"] if facts else None,
        "onnxruntime": {"version": ort.__version__, "providers": available_providers()},
        "bundled": [{"name": name, "file": file, "use": use, "default": name == DEFAULT_MODEL,
                     "installed": any((d / file).is_file() for d in model_dirs())}
                    for name, (file, use) in BUNDLED.items()],
    }
    return info


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return str(n)


def _fmt_shape(shape: list[int | str]) -> str:
    return "[" + ", ".join(str(d) for d in shape) + "]"


def format_info(info: dict[str, Any]) -> str:
    """The human-readable text of :func:`model_info`'s dict."""
    m = info["metadata"]
    mapped = [c for c in m["classes"] if c["visdrone_id"] is not None]
    dropped = len(m["classes"]) - len(mapped)
    rows: list[tuple[str, str]] = [
        ("model", info["path"]),
        ("size", _fmt_bytes(info["size_bytes"])),
        ("contract", str(m["contract"])),
        ("head", m["head"]),
        ("input size", f"{m['input_size'][1]}x{m['input_size'][0]} (WIDTHxHEIGHT; amot.input_size "
                       f"{m['input_size'][0]}x{m['input_size'][1]} is H x W)"),
    ]
    if m["head"] == "centernet" or m["stride"]:
        rows.append(("stride", str(m["stride"])))
    rows += [(k, v) for k, v in m["head_keys"].items()]
    rows += [
        ("classes", ", ".join(f"{c['name']} ({c['visdrone_id']})" for c in mapped)
         + "   [VisDrone category ids]" + (f"; {dropped} unmapped classes dropped" if dropped else "")),
    ]
    if m["class_map"] is not None:
        rows.append(("class map", json.dumps(m["class_map"])))
    if m["head"] == "centernet":
        rows += [("hm_sigmoid", "true" if m["hm_sigmoid"] else "false"), ("wh_format", m["wh_format"])]
    rows += [
        ("appearance map", f"id at stride {m['id_stride']}" if m["appearance"]
         else "none (tracking runs motion-only: no AMC, MTC or appearance cost)"),
        ("channel order", m["channel_order"]),
        ("normalisation", f"images = (pixels * {m['input_scale']:.6g} - {m['input_mean']}) / {m['input_std']}"),
        ("pad value", f"{m['pad_value']:g}"),
        ("reid_dim", str(m["reid_dim"])),
        ("source", m["source"] or "(not recorded)"),
    ]
    rows += [(f"meta {k}", v) for k, v in sorted(m["other"].items())]
    rows += [("input" if k == 0 else "", f"{i['name']} {_fmt_shape(i['shape'])} {i['type']}")
             for k, i in enumerate(info["inputs"])]
    rows += [("outputs" if k == 0 else "", f"{o['name']} {_fmt_shape(o['shape'])} {o['type']}")
             for k, o in enumerate(info["outputs"])]
    if info["opset"] is not None:
        rows.append(("opset", ", ".join(f"{v}" if d == "ai.onnx" else f"{d} {v}"
                                        for d, v in sorted(info["opset"].items()))))
    if info["int8"] is not None:
        ops = ", ".join(f"{n} x{c}" for n, c in sorted(info["quant_ops"].items()))
        rows.append(("int8 quantised", f"yes ({ops})" if info["int8"] else "no"))
    ort = info["onnxruntime"]
    rows.append(("onnxruntime", ort["version"]))
    rows.append(("providers", ", ".join(ort["providers"])))
    for k, b in enumerate(info["bundled"]):
        flags = " (default)" if b["default"] else ""
        flags += "" if b["installed"] else " [not installed]"
        rows.append(("bundled models" if k == 0 else "", f"{b['name']}{flags}: {b['file']} -- {b['use']}"))
    width = max(len(k) for k, _ in rows) + 2
    return "\n".join(f"{k + ':' if k else '':<{width}}{v}" for k, v in rows)


@click.command("info")
@click.argument("model", required=False, type=str)
@click.option("--json", "as_json", is_flag=True, help="Print the same information as JSON.")
def info(model: str | None, as_json: bool) -> None:
    """Show MODEL's amot metadata, inputs/outputs, opset, quantisation and onnxruntime providers.

    MODEL is a path or a bundled model's short name (coco, synth, synth-fp32); default: the
    default bundled model (coco). The bundled models are listed at the end.
    """
    data = model_info(model)
    click.echo(json.dumps(data, indent=2) if as_json else format_info(data))
