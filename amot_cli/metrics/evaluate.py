"""``evaluate(gt, pred)``: find the sequences, evaluate each, combine them as TrackEval does.

Ground truth (``gt_path``) may be

* a single file (``gt.txt`` or a VisDrone ``<seq>.txt``),
* a MOTChallenge sequence folder (``<seq>/gt/gt.txt`` [+ ``seqinfo.ini``]),
* a MOTChallenge benchmark root (folders ``<seq>/gt/gt.txt``),
* a VisDrone root (``annotations/<seq>.txt`` [+ ``sequences/<seq>/`` images]), detected
  automatically (``fmt=None`` then means ``visdrone``),
* a folder of ``<seq>.txt`` ground-truth files.

Predictions (``pred_path``) are one result file (single sequence) or a folder of
``<seq>.txt``. A gt sequence without a prediction file is evaluated with no predictions (a
warning is recorded); a prediction file without gt is an error.

Sequence length (frames): ``seqLength`` of ``seqinfo.ini``, else the number of images in
VisDrone's ``sequences/<seq>/``, else the last frame present in gt or predictions.
"""
from __future__ import annotations

import configparser
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amot_cli.errors import AmotError, InputFormatError
from amot_cli.io.mot_text import MotTable, atomic_write_text, read_mot, read_visdrone
from amot_cli.metrics import clear, hota, identity
from amot_cli.metrics.preprocess import FORMATS, VISDRONE_EVAL_IDS, class_names, class_views
from amot_cli.metrics.seqdata import build_seq_data

COMBINED = "COMBINED"
CLASS_AVG = "CLASS_AVG"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
_METRICS = {"hota": hota, "clear": clear, "identity": identity}

Metrics = dict[str, Any]  # flat metric name -> float, int or per-alpha int list


@dataclass
class SequenceInput:
    """Files of one sequence: gt, prediction (None = missing), known length in frames."""

    name: str
    gt_file: Path
    pred_file: Path | None
    num_frames: int | None = None
    visdrone_layout: bool = False   # gt from a VisDrone root's annotations/ (else MOT rows)


@dataclass
class EvalReport:
    """All numbers of one evaluation (TrackEval field names, fractions in [0, 1]).

    ``sequences[seq][row]`` and ``combined[row]`` are flat metric dicts; ``row`` is a class
    name (``"all"`` for ``mot``), and for multi-class formats also ``"COMBINED"`` (counts
    summed over classes) and ``"CLASS_AVG"`` (mean of the class scores).
    """

    fmt: str
    classes: tuple[str, ...]
    sequences: dict[str, dict[str, Metrics]]
    combined: dict[str, Metrics]
    warnings: list[str] = field(default_factory=list)

    @property
    def main_row(self) -> str:
        """The row that summarises a sequence: the class, or COMBINED over classes."""
        return self.classes[0] if len(self.classes) == 1 else COMBINED

    @property
    def overall(self) -> Metrics:
        """Metrics over all sequences (and classes)."""
        return self.combined[self.main_row]

    def to_dict(self) -> dict[str, Any]:
        return {"format": self.fmt, "classes": list(self.classes), "units": "fractions",
                "sequences": self.sequences, "combined": self.combined,
                "warnings": self.warnings}

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON atomically."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")


# ----------------------------------------------------------------------------- discovery

def _seqinfo_length(folder: Path) -> int | None:
    ini = folder / "seqinfo.ini"
    if not ini.is_file():
        return None
    parser = configparser.ConfigParser()
    try:
        parser.read(ini)
        return int(parser["Sequence"]["seqLength"])
    except (KeyError, ValueError, configparser.Error) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputFormatError(f"{ini}: no valid [Sequence] seqLength ({first})") from None


def _image_count(folder: Path) -> int | None:
    if not folder.is_dir():
        return None
    count = sum(1 for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    return count or None


def is_visdrone_root(path: Path) -> bool:
    """A folder with ``annotations/*.txt`` (VisDrone-MOT layout)."""
    return (path / "annotations").is_dir() and any((path / "annotations").glob("*.txt"))


def discover_gt(gt_path: str | Path) -> list[SequenceInput]:
    """Gt sequences under ``gt_path`` (see module doc), sorted by name, without predictions."""
    root = Path(gt_path)
    if root.is_file():
        seq = root.parent.parent if root.parent.name == "gt" else None
        name = seq.name if seq is not None else _file_sequence_name(root)
        return [SequenceInput(name, root, None, _seqinfo_length(seq) if seq else None,
                              root.parent.name == "annotations")]
    if not root.is_dir():
        raise AmotError(f"{root}: no such file or folder")
    if (root / "gt" / "gt.txt").is_file():
        return [SequenceInput(root.name, root / "gt" / "gt.txt", None, _seqinfo_length(root))]
    if is_visdrone_root(root):
        return [SequenceInput(f.stem, f, None, _image_count(root / "sequences" / f.stem), True)
                for f in sorted((root / "annotations").glob("*.txt"))]
    seqs = [SequenceInput(d.name, d / "gt" / "gt.txt", None, _seqinfo_length(d))
            for d in sorted(root.iterdir()) if (d / "gt" / "gt.txt").is_file()]
    if not seqs:
        seqs = [SequenceInput(_file_sequence_name(f), f, None) for f in sorted(root.glob("*.txt"))]
    if not seqs:
        raise AmotError(f"{root}: no ground truth found (expected gt.txt, <seq>/gt/gt.txt, "
                        "annotations/<seq>.txt or <seq>.txt files)")
    return seqs


def _file_sequence_name(path: Path) -> str:
    """A ground-truth file's sequence name: ``clip.gt.txt`` (ground truth beside a clip, as
    ``amot track`` finds it) -> ``clip``, ``seq.txt`` -> ``seq``."""
    stem = path.stem
    return stem[:-3] if stem.endswith(".gt") and len(stem) > 3 else stem


def attach_predictions(seqs: list[SequenceInput], pred_path: str | Path) -> list[str]:
    """Set each sequence's prediction file; returns warnings for missing ones."""
    pred = Path(pred_path)
    if pred.is_file():
        if len(seqs) != 1:
            raise AmotError(f"{pred}: a single prediction file, but the ground truth has "
                            f"{len(seqs)} sequences; give a folder of <seq>.txt files")
        seqs[0].pred_file = pred
        return []
    if not pred.is_dir():
        raise AmotError(f"{pred}: no such file or folder")
    files = {f.stem: f for f in pred.glob("*.txt")}
    names = {s.name for s in seqs}
    extra = sorted(set(files) - names)
    if extra:
        raise AmotError(f"{pred}: predictions without ground truth: {', '.join(extra)}")
    if not names & set(files):
        raise AmotError(f"{pred}: no prediction file for any of the {len(seqs)} sequence(s) "
                        f"(expected <seq>.txt, e.g. {seqs[0].name}.txt)")
    warnings = []
    for seq in seqs:
        seq.pred_file = files.get(seq.name)
        if seq.pred_file is None:
            warnings.append(f"no prediction file for sequence {seq.name} "
                            f"(expected {pred / (seq.name + '.txt')}); evaluated as empty")
    return warnings


# ----------------------------------------------------------------------------- evaluation

def _flat(results: dict[str, dict[str, Any]]) -> Metrics:
    """One flat dict from the per-metric results (HOTA arrays summarised)."""
    out: Metrics = dict(hota.summary(results["hota"]))
    for name in ("clear", "identity"):
        for key, value in results[name].items():
            out[key] = int(value) if isinstance(value, (int, np.integer)) else float(value)
    return out


def _combine(parts: list[dict[str, dict[str, Any]]], class_average: bool = False
             ) -> dict[str, dict[str, Any]]:
    """Per-metric results combined: counts summed (sequences, or classes detection-averaged),
    or for ``class_average`` the mean of the class scores."""
    return {name: (m.combine_class_average if class_average else m.combine)(
        [p[name] for p in parts]) for name, m in _METRICS.items()}


def evaluate_tables(tables: dict[str, tuple[MotTable, MotTable, int | None]], fmt: str = "mot",
                    sources: dict[str, tuple[str, str]] | None = None) -> EvalReport:
    """Evaluate in-memory sequences ``name -> (gt, predictions, num_frames or None)``.

    ``sources`` optionally names the gt / prediction file of each sequence for messages.
    """
    if fmt not in FORMATS:
        raise AmotError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    classes = class_names(fmt)
    raw: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}  # seq -> class -> metric -> res
    no_gt: list[str] = []  # sequences without evaluable ground truth: their predictions are FP
    pred_warnings: list[str] = []
    for seq, (gt, pred, num_frames) in tables.items():
        gt_src, pred_src = (sources or {}).get(seq, (f"{seq} gt", f"{seq} prediction"))
        length = num_frames or max(1, int(max(gt.frames.max(initial=0), pred.frames.max(initial=0))))
        views = class_views(gt, pred, fmt, pred_source=pred_src, gt_source=gt_src)
        if fmt == "visdrone" and len(pred) and not np.isin(pred.classes, list(VISDRONE_EVAL_IDS.values())).any():
            found = ", ".join(str(c) for c in np.unique(pred.classes)[:5])
            pred_warnings.append(f"{pred_src}: none of its {len(pred)} rows is of a class evaluated under "
                                 f"--format {fmt} (class ids found: {found}); all count as missed")
        if sum(len(v[1]) for v in views) == 0:
            no_gt.append(f"{gt_src}: ground truth " + ("is empty" if len(gt) == 0 else
                         f"has no evaluable rows under --format {fmt} (all flagged 0, ignored, or of "
                         "classes not evaluated)"))
        raw[seq] = {}
        for name, gt_view, pred_view in views:
            data = build_seq_data(gt_view, pred_view, length, gt_src, pred_src)
            raw[seq][name] = {key: m.eval_sequence(data) for key, m in _METRICS.items()}

    def rows(by_class: dict[str, dict[str, dict[str, Any]]]) -> dict[str, Metrics]:
        out = {name: _flat(res) for name, res in by_class.items()}
        if len(classes) > 1:
            parts = [by_class[c] for c in classes]
            out[COMBINED] = _flat(_combine(parts))
            out[CLASS_AVG] = _flat(_combine(parts, class_average=True))
        return out

    if no_gt and len(no_gt) == len(tables):  # nothing to evaluate at all: a wrong file or --format
        raise AmotError(no_gt[0])
    sequences = {seq: rows(by_class) for seq, by_class in raw.items()}
    combined_by_class = {c: _combine([raw[s][c] for s in raw]) for c in classes}
    return EvalReport(fmt=fmt, classes=classes, sequences=sequences, combined=rows(combined_by_class),
                      warnings=[f"{m}; its predictions count as false positives (as in TrackEval)"
                                for m in no_gt] + pred_warnings)


def evaluate(gt_path: str | Path, pred_path: str | Path, fmt: str | None = None) -> EvalReport:
    """Evaluate predictions against ground truth on disk (layouts: see the module doc).

    ``fmt`` is ``"mot"``, ``"mot17"`` or ``"visdrone"``; None picks ``visdrone`` for a
    VisDrone root and ``mot`` otherwise.
    """
    if fmt is None:
        fmt = "visdrone" if Path(gt_path).is_dir() and is_visdrone_root(Path(gt_path)) else "mot"
    seqs = discover_gt(gt_path)
    warnings = attach_predictions(seqs, pred_path)
    reader = read_visdrone if fmt == "visdrone" else read_mot
    tables: dict[str, tuple[MotTable, MotTable, int | None]] = {}
    sources: dict[str, tuple[str, str]] = {}
    for seq in seqs:
        # the file layout decides how gt is read, the format only which rules apply: the
        # MOTChallenge-layout gt that ``amot synth`` writes evaluates under VisDrone rules too
        gt = (read_visdrone if seq.visdrone_layout else read_mot)(seq.gt_file)
        pred = reader(seq.pred_file) if seq.pred_file is not None else MotTable.empty()
        tables[seq.name] = (gt, pred, seq.num_frames)
        sources[seq.name] = (str(seq.gt_file), str(seq.pred_file or "(no predictions)"))
    report = evaluate_tables(tables, fmt, sources)
    report.warnings = warnings + report.warnings
    return report
