"""Benchmark reports: machine notes, model notes, markdown tables and the result files
(``benchmarks/results/<name>.json`` + ``.md``) every benchmark script writes."""
from __future__ import annotations

import datetime as dt
import json
import os
import platform
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from amot_cli.detect.onnx_model import OnnxDetector

REPO = Path(__file__).resolve().parents[1]
COMBINED = "COMBINED"      # the row summing every class
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def training_jobs() -> list[str]:
    """Command lines of running training processes (``amot train``; they load the machine)."""
    found: list[str] = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            cmd = cmdline.read_bytes().replace(b"\0", b" ").decode().strip()
        except OSError:
            continue
        words = cmd.split()
        training = "export.train" in cmd or any(w.endswith("amot") and words[i + 1:i + 2] == ["train"]
                                                for i, w in enumerate(words))
        if training and cmd not in found:
            found.append(cmd)
    return found


def machine_info() -> dict[str, Any]:
    """nproc, CPU model, load average and whether the training job is running."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import onnxruntime

    jobs = training_jobs()
    return {"date": dt.datetime.now().isoformat(timespec="seconds"), "nproc": os.cpu_count(),
            "cpu": cpu, "loadavg_1_5_15": list(os.getloadavg()), "python": platform.python_version(),
            "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "blas_threads_env": {v: os.environ.get(v) for v in BLAS_VARS},
            "loaded_by_training_job": bool(jobs), "training_jobs": jobs[:2]}


def model_info(detector: OnnxDetector) -> dict[str, Any]:
    bundled = detector.path.resolve().parent == (REPO / "models").resolve()
    return {"file": detector.path.name, "path": str(detector.path), "source": detector.meta.source,
            "input_hw": list(detector.input_hw), "classes": list(detector.meta.classes),
            "provisional": not bundled}


def model_labels(paths: Sequence[str | Path]) -> dict[str, str]:
    """Table label of each model path: its file name, or the path as given where two of the
    models share a file name (e.g. ``models/x.onnx`` and ``runs/new/x.onnx``)."""
    names = [Path(p).name for p in paths]
    return {str(p): (Path(p).name if names.count(Path(p).name) == 1 else str(p)) for p in paths}


def fmt_cell(v: Any, key: str = "") -> str:
    """Fractions as percentages with one decimal; counts as integers."""
    if v is None:
        return "–"
    if isinstance(v, float) and key in ("HOTA", "DetA", "AssA", "MOTA", "IDF1"):
        return f"{100 * v:.1f}"
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def header_lines(title: str, payload: dict[str, Any]) -> list[str]:
    m, mach = payload.get("model"), payload["machine"]
    lines = [f"## {title}", ""]
    if m:
        tag = "PROVISIONAL (development model)" if m["provisional"] else "bundled model"
        lines.append(f"Model `{m['file']}` ({tag}), source: `{m['source']}`, input {m['input_hw'][0]}x"
                     f"{m['input_hw'][1]}.  ")
    lines.append(f"{mach['date']}, {mach['nproc']} x {mach['cpu']}, load {mach['loadavg_1_5_15'][0]:.1f}"
                 f"{', training job running' if mach['loaded_by_training_job'] else ''}.  ")
    if "command" in payload:
        lines.append(f"Command: `{payload['command']}`")
    return lines + [""]


def report_path(out: str | Path, suffix: str) -> Path:
    """The ``suffix`` (".json" / ".md") file of the report ``--out`` names: ``out`` is a stem, or
    the stem with ".json" or ".md". Not ``Path.with_suffix``: a stem such as ``runs/iou_0.5``
    would lose its ".5", and two reports of one sweep would overwrite each other."""
    out = Path(out)
    stem = out.with_suffix("") if out.suffix in (".json", ".md") else out
    return stem.with_name(stem.name + suffix)


def write_results(out_dir: str | Path, name: str, payload: dict[str, Any], markdown: str) -> None:
    """``<out>/<name>.json`` and ``<out>/<name>.md``; the markdown is printed too."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(payload, indent=1, default=str) + "\n")
    (out / f"{name}.md").write_text(markdown + "\n")
    print(markdown)


def command_line() -> str:
    return "python " + " ".join([os.path.relpath(sys.argv[0], REPO), *sys.argv[1:]])


COLUMN_NAMES = {"IDSW": "IDs", "CLR_FP": "FP", "CLR_FN": "FN"}


@dataclass
class Table:
    """One markdown table: rows are (label, spec name); columns per split group."""

    title: str
    rows: list[tuple[str, str]]
    columns: Sequence[str] = ("HOTA", "AssA", "IDF1", "MOTA", "IDSW")
    groups: Sequence[str] | None = None        # None: every split, then "combined"
    speed: bool = True
    note: str = ""


def render_table(table: Table, results: dict[str, dict[str, Any]]) -> str:
    first = results[table.rows[0][1]]["metrics"]
    groups = [g for g in (table.groups or first.keys()) if g in first] or list(first)
    headers = ["", *[f"{g} {COLUMN_NAMES.get(c, c)}" for g in groups for c in table.columns]]
    if table.speed:
        headers += ["tracker ms/frame", "tracker FPS"]
    body = []
    for label, name in table.rows:
        r = results[name]
        row = [label, *[fmt_cell(r["metrics"][g][COMBINED].get(c), c) for g in groups for c in table.columns]]
        if table.speed:
            row += [f"{r['tracker_ms_per_frame']:.2f}", fmt_cell(r["tracker_fps"])]
        body.append(row)
    parts = [f"### {table.title}", ""]
    if table.note:
        parts += [table.note, ""]
    return "\n".join(parts + [markdown_table(headers, body), ""])
