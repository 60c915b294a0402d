"""Shared machinery of the accuracy benchmarks: the fixed synthetic split, one detector pass
per frame feeding many trackers in lockstep, evaluation.

The network runs ONCE per frame; the same ``Detections`` + ``ReidFrame`` go to every
tracker, one :class:`~amot_cli.tracking.tracker.Tracker` per :class:`TrackerSpec` (trackers
that use the ReID map get their own, untimed copy of it, so that none pays for or profits
from another's cached per-map summary). A spec with ``stride = s`` is fed frames 1, 1+s,
1+2s, ... of the same pass (original frame numbers kept) and is evaluated against the
ground truth of exactly those frames. A stride-s tracker
is built with ``frame_rate = fps / s`` (the rate it actually sees frames at, so a Lost track
survives the same wall-clock time as at stride 1, as ``amot track --frame-stride`` does).

Result files, machine notes and markdown tables are :mod:`benchmarks.report` (re-exported here).

Evaluation is ``amot_cli.metrics.evaluate_tables(fmt="visdrone")``: ignored regions dropped,
the five VisDrone classes evaluated on their own rows, summed over classes (``COMBINED``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol, Sequence

import numpy as np

from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.detections import Detections, ReidFrame
from amot_cli.io.mot_text import MotTable, read_mot
from amot_cli.io.sources import open_mot, open_source
from amot_cli.metrics import evaluate_tables
from amot_cli.synth import RENDER_VERSION
from amot_cli.synth.writer import write_sequences
from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.tracker import STEPS, Tracker
from benchmarks.report import (  # noqa: F401  (re-exported: the scripts use common.*)
    BLAS_VARS, COLUMN_NAMES, COMBINED, REPO, Table, command_line, fmt_cell, header_lines,
    machine_info, markdown_table, model_info, model_labels, render_table, training_jobs,
    write_results)

RESULTS_DIR = REPO / "benchmarks" / "results"
DEFAULT_DATA_DIR = REPO / "data" / "benchmarks"   # /data/ is git-ignored
METRIC_KEYS = ("HOTA", "DetA", "AssA", "MOTA", "IDF1", "IDSW", "MT", "ML", "CLR_FP", "CLR_FN")
INT8_MODEL, FP32_MODEL = "amot-synth-s-int8.onnx", "amot-synth-s.onnx"


# ----------------------------------------------------------------------------- the split

@dataclass(frozen=True)
class Split:
    """``num_seqs`` sequences of ``frames`` frames written by ``amot synth --preset P --seed S``."""

    name: str
    preset: str
    seed: int
    num_seqs: int
    frames: int


FIXED_SEEDS = {"uav": 2000, "hard": 3000}   # the project's fixed split


def default_splits(frames: int = 80, num_seqs: int = 10,
                   seeds: dict[str, int] | None = None) -> list[Split]:
    """The benchmark splits: ``uav`` seed 2000 and ``hard`` seed 3000 (the fixed split), or
    the seeds given per split name (``--split-seeds``; held-out checks on new scenes)."""
    chosen = {**FIXED_SEEDS, **(seeds or {})}
    return [Split(name, name, chosen[name], num_seqs, frames) for name in FIXED_SEEDS]


def parse_split_seeds(text: str) -> dict[str, int]:
    """``"uav=2100,hard=3100"`` -> ``{"uav": 2100, "hard": 3100}``; a bad value is a one-line
    argparse error."""
    seeds: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, _, value = part.partition("=")
        if name not in FIXED_SEEDS or not value.strip().isdigit():
            raise argparse.ArgumentTypeError(
                f"{part!r}: expected NAME=SEED with NAME in {', '.join(FIXED_SEEDS)}")
        seeds[name] = int(value)
    return seeds


def args_splits(args: argparse.Namespace) -> list[Split]:
    """The splits chosen by the common arguments (``--splits``, ``--split-seeds``)."""
    return [sp for sp in default_splits(args.frames, args.num_seqs, getattr(args, "split_seeds", None))
            if sp.name in args.splits]


@dataclass
class BenchSeq:
    """One benchmark sequence on disk with its ground truth."""

    split: str
    name: str
    path: Path
    gt: MotTable
    num_frames: int
    fps: float


def ensure_split(data_dir: Path, split: Split) -> list[BenchSeq]:
    """Write the split under ``data_dir/<name>-n<num_seqs>-f<frames>`` (``<name>-s<seed>-...`` for
    a seed other than the fixed split's) unless it is there."""
    seed_tag = "" if split.seed == FIXED_SEEDS.get(split.name) else f"-s{split.seed}"
    root = data_dir / f"{split.name}{seed_tag}-n{split.num_seqs}-f{split.frames}"
    marker = root / "split.json"
    want = {"preset": split.preset, "seed": split.seed, "num_seqs": split.num_seqs,
            "frames": split.frames, "size": [1280, 720], "fps": 30.0, "render": RENDER_VERSION}
    have = json.loads(marker.read_text()) if marker.is_file() else {}
    if {k: v for k, v in have.items() if k != "sequences"} != want or "sequences" not in have:
        print(f"writing split: amot synth {root} --preset {split.preset} --num-seqs {split.num_seqs} "
              f"--frames {split.frames} --seed {split.seed}", file=sys.stderr)
        written = write_sequences(root, split.num_seqs, split.frames, split.seed, split.preset,
                                  overwrite=True)
        marker.write_text(json.dumps({**want, "sequences": [w.name for w in written]}, indent=1))
    srcs = [open_mot(root / name) for name in json.loads(marker.read_text())["sequences"]]
    return [BenchSeq(split.name, src.name, src.path, read_mot(src.path / "gt" / "gt.txt"),
                     int(src.num_frames or 0), float(src.fps)) for src in srcs]


def load_splits(args: argparse.Namespace) -> list[BenchSeq]:
    """All sequences of the splits chosen by the common arguments."""
    seqs: list[BenchSeq] = []
    for split in args_splits(args):
        seqs.extend(ensure_split(Path(args.data_dir), split))
    return seqs


# ----------------------------------------------------------------------------- lockstep runner

class FrameSink(Protocol):
    """Receives the detector output of every frame of every sequence."""

    def begin(self, seq: BenchSeq) -> None: ...

    def frame(self, number: int, dets: Detections, reid: ReidFrame, image_hw: tuple[int, int]) -> None: ...

    def end(self, seq: BenchSeq) -> None: ...


@dataclass
class TrackerSpec:
    """One tracker configuration in a benchmark table; ``name`` is unique in a run."""

    name: str
    config: TrackerConfig
    stride: int = 1
    label: str = ""

    def describe(self) -> dict[str, Any]:
        base = TrackerConfig().to_dict()
        diff = {k: v for k, v in self.config.to_dict().items() if base[k] != v}
        return {"name": self.name, "label": self.label or self.name, "stride": self.stride,
                "config_vs_default": diff}


@dataclass
class TrackerRun:
    """What one spec produced: result tables per sequence, timing."""

    spec: TrackerSpec
    tables: dict[str, MotTable] = field(default_factory=dict)
    frames_fed: int = 0
    update_s: float = 0.0
    step_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STEPS, 0.0))

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.update_s / max(self.frames_fed, 1)


class TrackerSink:
    """Feeds one spec's tracker; collects its MOT rows (frame, id, box, score, class)."""

    def __init__(self, spec: TrackerSpec) -> None:
        self.run = TrackerRun(spec)
        self._tracker: Tracker | None = None
        self._rows: list[tuple[np.ndarray, ...]] = []

    def begin(self, seq: BenchSeq) -> None:
        self._tracker = Tracker(self.run.spec.config, frame_rate=seq.fps / self.run.spec.stride)
        self._rows = []

    def frame(self, number: int, dets: Detections, reid: ReidFrame, image_hw: tuple[int, int]) -> None:
        if (number - 1) % self.run.spec.stride or self._tracker is None:
            return
        cfg = self.run.spec.config
        if reid is not None and (cfg.amc or cfg.mtc):
            # Own frame, same (read-only) arrays: the response summary is cached in
            # ``ReidFrame.derived`` and would otherwise be paid by the first tracker and reused
            # by the others (``replace`` alone would pass the same dict on).
            reid = dataclasses.replace(reid, derived={}, normalised=True)
        t0 = time.perf_counter()
        out = self._tracker.update(dets, reid, image_hw)
        self.run.update_s += time.perf_counter() - t0
        self.run.frames_fed += 1
        for k, v in self._tracker.last_timings.items():
            self.run.step_s[k] += v
        b = out.boxes_xyxy.astype(np.float64)
        self._rows.append((np.full(len(out), number), out.ids, np.c_[b[:, :2], b[:, 2:] - b[:, :2]],
                           out.scores, out.classes))

    def end(self, seq: BenchSeq) -> None:
        if not self._rows:
            self.run.tables[seq.name] = MotTable.empty()
            return
        f, i, b, s, c = (np.concatenate(col) for col in zip(*self._rows))
        self.run.tables[seq.name] = MotTable(f.astype(np.int32), i.astype(np.int32),
                                             b.reshape(-1, 4).astype(np.float64), s.astype(np.float32),
                                             c.astype(np.int32), np.full(len(f), -1, np.float32))


@dataclass
class DetectorStats:
    frames: int = 0
    seconds: float = 0.0


def run_lockstep(seqs: Iterable[BenchSeq], detector: OnnxDetector, specs: Sequence[TrackerSpec],
                 extra_sinks: Sequence[FrameSink] = ()) -> tuple[dict[str, TrackerRun], DetectorStats]:
    """One detector pass over every frame; every spec's tracker (and every extra sink) sees it.

    Specs with the same config and stride share one tracker (their names map to one run).
    """
    by_key: dict[str, TrackerSink] = {}
    names: dict[str, TrackerSink] = {}
    for spec in specs:
        key = json.dumps([spec.config.to_dict(), spec.stride], sort_keys=True, default=str)
        sink = by_key.setdefault(key, TrackerSink(spec))
        if names.setdefault(spec.name, sink) is not sink:
            raise ValueError(f"tracker spec name {spec.name!r} used for two different configs")
    trackers = list(by_key.values())
    sinks = [*trackers, *extra_sinks]
    stats = DetectorStats()
    for seq in seqs:
        t_seq = time.perf_counter()
        for sink in sinks:
            sink.begin(seq)
        for number, image in open_source(seq.path).frames(max_frames=seq.num_frames):
            t0 = time.perf_counter()
            dets, reid = detector.detect(image)
            stats.seconds += time.perf_counter() - t0
            # Rotate the order each frame: the trackers right after the network run while
            # onnxruntime's threads still spin, so a fixed order would bias their timings.
            k = stats.frames % max(len(trackers), 1)
            stats.frames += 1
            for sink in [*trackers[k:], *trackers[:k], *extra_sinks]:
                sink.frame(number, dets, reid, image.shape[:2])
        for sink in sinks:
            sink.end(seq)
        print(f"  {seq.name}: {seq.num_frames} frames, {len(by_key)} trackers, "
              f"{time.perf_counter() - t_seq:.1f} s", file=sys.stderr)
    return {name: sink.run for name, sink in names.items()}, stats


# ----------------------------------------------------------------------------- evaluation

def stride_gt(gt: MotTable, stride: int) -> MotTable:
    """Ground-truth rows of frames 1, 1+stride, ... (original numbering)."""
    return gt if stride == 1 else gt.select((gt.frames - 1) % stride == 0)


def evaluate_tables_by_split(seqs: Sequence[BenchSeq], tables: dict[str, MotTable], stride: int = 1
                             ) -> dict[str, dict[str, dict[str, Any]]]:
    """``{split or "combined": {row: metrics}}`` for result tables keyed by sequence name;
    rows: ``COMBINED`` (counts summed over classes), ``CLASS_AVG`` and each class."""
    groups: dict[str, list[BenchSeq]] = {}
    for s in seqs:
        groups.setdefault(s.split, []).append(s)
    if len(groups) > 1:
        groups["combined"] = list(seqs)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for group, members in groups.items():
        report = evaluate_tables({s.name: (stride_gt(s.gt, stride), tables.get(s.name, MotTable.empty()),
                                           s.num_frames) for s in members}, fmt="visdrone")
        out[group] = {row: {k: m[k] for k in METRIC_KEYS if k in m} for row, m in report.combined.items()}
    return out


_EVAL_CACHE: dict[int, dict[str, Any]] = {}


def evaluate_run(seqs: Sequence[BenchSeq], spec: TrackerSpec, run: TrackerRun) -> dict[str, Any]:
    """Metrics per split + combined, plus the tracker's speed on the detections it was fed.

    A run shared by several specs (or benchmarks) is evaluated once.
    """
    if id(run) not in _EVAL_CACHE:
        _EVAL_CACHE[id(run)] = evaluate_tables_by_split(seqs, run.tables, run.spec.stride)
    res = _EVAL_CACHE[id(run)]
    steps = {k: round(1000.0 * v / max(run.frames_fed, 1), 3) for k, v in run.step_s.items()}
    return {**spec.describe(), "metrics": res, "frames_fed": run.frames_fed,
            "tracker_ms_per_frame": round(run.ms_per_frame, 3),
            "tracker_fps": round(1000.0 / run.ms_per_frame, 1) if run.ms_per_frame > 0 else None,
            "step_ms": steps}


# ----------------------------------------------------------------------------- CLI + environment

def add_common_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--model", default=str(REPO / "models" / INT8_MODEL),
                    help=f"ONNX model (default: the bundled models/{INT8_MODEL})")
    ap.add_argument("--data-dir", default=str(DEFAULT_DATA_DIR), help="where the split is written")
    ap.add_argument("--frames", type=int, default=80, help="frames per sequence")
    ap.add_argument("--num-seqs", type=int, default=10, help="sequences per split")
    ap.add_argument("--splits", nargs="+", default=["uav", "hard"], choices=["uav", "hard"])
    ap.add_argument("--split-seeds", type=parse_split_seeds, default={}, metavar="uav=S,hard=S",
                    help="other seeds than the fixed split's (uav=2000, hard=3000): the same "
                         "benchmarks on new scenes; their data get their own folders")
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--out", default=str(RESULTS_DIR), help="results folder")
    add_blas_arg(ap)


def add_blas_arg(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS threads of the NumPy association (0: leave the environment as is); "
                         "1 is much faster on 2 shared cores, see results/association.md")


def ensure_blas_threads(n: int) -> None:
    """Re-exec this script with ``n`` BLAS threads unless the environment already says so
    (BLAS reads the variables once, when NumPy loads)."""
    if n and not all(os.environ.get(v) == str(n) for v in BLAS_VARS):
        env = {**os.environ, **{v: str(n) for v in BLAS_VARS}}
        sys.stdout.flush()
        os.execve(sys.executable, [sys.executable, *sys.argv], env)


def make_detector(args: argparse.Namespace) -> OnnxDetector:
    return OnnxDetector(args.model, threads=args.threads)


def finish_benchmark(name: str, title: str, args: argparse.Namespace, seqs: Sequence[BenchSeq],
                     specs: Sequence[TrackerSpec], runs: dict[str, TrackerRun], det: DetectorStats,
                     detector: OnnxDetector, tables: Sequence[Table | Callable[[dict], str]],
                     notes: Sequence[str] = (), extra: dict[str, Any] | None = None,
                     more_results: dict[str, Any] | None = None
                     ) -> dict[str, Any]:
    """Evaluate every spec, write ``<out>/<name>.json|.md`` and return the payload.

    ``tables`` are :class:`Table` or functions of the results returning markdown;
    ``more_results`` (already evaluated, e.g. peers) join the spec results.
    """
    t0 = time.perf_counter()
    results = {s.name: evaluate_run(seqs, s, runs[s.name]) for s in specs}
    results.update(more_results or {})
    splits = [sp.__dict__ for sp in args_splits(args)]
    payload: dict[str, Any] = {
        "benchmark": name, "command": command_line(), "machine": machine_info(),
        "model": model_info(detector), "splits": splits, "sequences": [s.name for s in seqs],
        "detector_ms_per_frame": round(1000.0 * det.seconds / max(det.frames, 1), 2),
        "results": results, **(extra or {})}
    split_txt = ", ".join(f"`{sp['name']}` ({sp['num_seqs']} x {sp['frames']} frames, seed "
                          f"{sp['seed']})" for sp in splits)
    lines = header_lines(title, payload)
    lines += [f"Split: {split_txt}; evaluation `visdrone` rules, classes summed (COMBINED). "
              f"Percentages; IDs = identity switches. Detector {payload['detector_ms_per_frame']} "
              "ms/frame (shared by all rows; tracker time excludes it).", ""]
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    lines += [render_table(t, results) if isinstance(t, Table) else t(results) for t in tables]
    print(f"  evaluated {len(specs)} rows in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    write_results(args.out, name, payload, "\n".join(lines))
    return payload


def split_tables(title: str, rows: list[tuple[str, str]], note: str = "",
                 combined: Sequence[str] = ("HOTA", "AssA", "IDF1", "MOTA", "IDSW"),
                 per_split: Sequence[str] = ("HOTA", "IDF1", "MOTA", "IDSW")) -> list[Table]:
    """The combined table (with tracker speed) followed by the per-split table."""
    return [Table(f"{title} — combined", rows, combined, ("combined",), True, note),
            Table(f"{title} — per split", rows, per_split, ("uav", "hard"), False)]


def standalone_main(doc: str, specs, finish, argv: list[str] | None = None, add_args=None,
                    extra_sinks=None) -> None:
    """The ``main`` of one benchmark script run on its own: parse the common arguments (plus
    ``add_args``), one lockstep detector pass over the split, then the script's ``finish``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    add_common_args(ap)
    if add_args is not None:
        add_args(ap)
    args = ap.parse_args(argv)
    ensure_blas_threads(args.blas_threads)
    seqs = load_splits(args)
    detector = make_detector(args)
    runs, det = run_lockstep(seqs, detector, specs(args), extra_sinks(args) if extra_sinks else ())
    finish(args, seqs, runs, det, detector)
