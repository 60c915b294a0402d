"""Run ``amot track`` over many sources: output folder, resume, parallel workers, summary, eval.

``summary.json`` (written atomically after every sequence) records per sequence the status,
frames, tracks, per-stage timings and outputs, plus the model and the tracker config. A broken
source is recorded and the batch goes on; the caller reports failures at the end. Every
source given appears in it: a tracked one under ``sequences`` (a partial one there and under
``failures``), one that could not be opened under ``failures``. ``--eval`` adds ``evaluation``.
"""
from __future__ import annotations

import datetime as dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from amot_cli import __version__
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.errors import AmotError
from amot_cli.io.mot_text import atomic_write_text
from amot_cli.io.sources import FrameSource
from amot_cli.pipeline import SequenceResult, TrackOptions
from amot_cli.runners import BatchJob, Runner
from amot_cli.runners.local import LocalRunner
from amot_cli.tracking.config import TrackerConfig


@dataclass
class DetectorSpec:
    """How to build the detector (a worker process builds its own)."""

    model: str | None = None
    providers: list[str] | None = None
    threads: int | None = None
    input_hw: tuple[int, int] | None = None
    class_names: list[str] | None = None

    def build(self) -> OnnxDetector:
        return OnnxDetector(self.model, self.providers, self.threads, self.input_hw,
                            class_names=self.class_names)


@dataclass
class BatchResult:
    results: list[SequenceResult] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failures: list[tuple[str, str]] = field(default_factory=list)  # (source, one-line reason)
    interrupted: bool = False
    summary: "Summary | None" = None


def next_run_dir(root: Path, name: str = "exp") -> Path:
    """``root/exp``, or the first free ``root/expN`` (N = 2, 3, ...)."""
    if not (root / name).exists():
        return root / name
    n = 2
    while (root / f"{name}{n}").exists():
        n += 1
    return root / f"{name}{n}"


def latest_run_dir(root: Path, name: str = "exp") -> Path | None:
    runs = [p for p in root.glob(f"{name}*") if p.is_dir() and (p.name == name or p.name[len(name):].isdigit())]
    return max(runs, key=lambda p: int(p.name[len(name):] or 1)) if runs else None


def ensure_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".amot-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise AmotError(f"cannot write to output folder {out_dir}: {exc.strerror or exc}") from None


class Summary:
    """summary.json: merged with an earlier run's entries when resuming."""

    def __init__(self, out_dir: Path, spec: DetectorSpec, detector: OnnxDetector, config: TrackerConfig,
                 opts: TrackOptions, resume: bool) -> None:
        self.path = out_dir / "summary.json"
        self.sequences: dict[str, dict] = {}
        if resume and self.path.is_file():
            try:
                self.sequences = {s["name"]: s for s in json.loads(self.path.read_text())["sequences"]}
            except (ValueError, KeyError, TypeError):
                self.sequences = {}
        self.head = {
            "amot_version": __version__, "created": dt.datetime.now().isoformat(timespec="seconds"),
            "model": {"path": str(detector.path), "source": detector.meta.source, "head": detector.meta.head,
                      "input_hw": list(detector.input_hw), "classes": list(detector.meta.classes),
                      "providers": detector.session.get_providers(), "threads": spec.threads},
            "tracker_config": config.to_dict(),
            "options": {"save_video": opts.save_video, "format": opts.fmt, "frame_stride": opts.frame_stride,
                        "max_frames": opts.max_frames},
        }
        self.failures: list[dict] = []
        self.evaluation: dict | None = None

    def complete(self, source: FrameSource, out_dir: Path, opts: TrackOptions) -> bool:
        entry = self.sequences.get(source.name)
        if source.live or not entry or entry.get("status") != "ok":  # a stream is never complete
            return False
        need = [out_dir / f"{source.name}.txt"] + ([out_dir / f"{source.name}.mp4"] if opts.save_video else [])
        return all(p.is_file() for p in need)

    def record(self, result: SequenceResult | None = None, notes: dict | None = None,
               failure: tuple[str, str] | None = None, status: str = "failed") -> None:
        """Add a sequence result and/or a failure ``(source, reason)`` (status ``failed``,
        ``partial`` or ``interrupted``), then rewrite the file."""
        if result is not None:
            self.sequences[result.name] = {**result.to_dict(), **(notes or {})}
        if failure is not None:
            self.failures.append({"source": failure[0], "status": status, "error": failure[1]})
        self.write()

    def record_evaluation(self, evaluation: dict) -> None:
        """The ``--eval`` metrics (and gates) of this run."""
        self.evaluation = evaluation
        self.write()

    def write(self) -> None:
        data = {**self.head, "sequences": sorted(self.sequences.values(), key=lambda s: s["name"]),
                "failures": self.failures}
        if self.evaluation is not None:
            data["evaluation"] = self.evaluation
        atomic_write_text(self.path, json.dumps(data, indent=2, default=str) + "\n")


def failure_reason(source: str, name: str | None, reason: str) -> str:
    """``reason`` without a leading ``<source>:`` or ``<name>:`` -- the caller names the source
    once (``half.mp4: frame 12: ...``, not ``half.mp4: half: frame 12: ...``)."""
    for prefix in (source, name):
        if prefix and reason.startswith(f"{prefix}: "):
            return reason[len(prefix) + 2:]
    return reason


def run_batch(sources: list[FrameSource], spec: DetectorSpec, detector: OnnxDetector, config: TrackerConfig,
              out_dir: Path, opts: TrackOptions, workers: int = 1, resume: bool = False,
              quiet: bool = False, echo=print, runner: Runner | None = None,
              unopened: list[tuple[str, str]] = ()) -> BatchResult:
    """Track every source with ``runner`` (default: :class:`LocalRunner` with ``workers``);
    returns what happened to each (failures do not raise).

    unopened: ``(input, reason)`` of the inputs that could not be opened as sources; they are
    recorded in the summary (and the result's failures) first.
    """
    summary = Summary(out_dir, spec, detector, config, opts, resume)
    batch = BatchResult(summary=summary)
    for src_text, reason in unopened:
        reason = failure_reason(src_text, None, reason)
        batch.failures.append((src_text, reason))
        summary.record(failure=(src_text, reason))
    todo = []
    for src in sources:
        if resume and summary.complete(src, out_dir, opts):
            batch.skipped.append(src.name)
        else:
            todo.append(src)
    if batch.skipped and not quiet:
        echo(f"resume: skipping {len(batch.skipped)} complete sequence(s)")

    finished = [0]

    def done(src: FrameSource, res: SequenceResult | None, reason: str | None, notes: dict) -> None:
        where = src.location
        if reason == "interrupted":  # stopped by a signal: recorded, not a failure of the source
            summary.record(failure=(where, reason), status="interrupted")
            return
        finished[0] += 1
        k = finished[0]
        if res is not None:
            batch.results.append(res)
            if res.status not in ("ok", "stopped"):
                why = failure_reason(where, src.name, res.error or res.status)
                batch.failures.append((where, why))
                summary.record(res, notes, failure=(where, why), status=res.status)
            else:
                summary.record(res, notes)
            if not quiet:
                fps = res.frames / res.wall_s if res.wall_s else 0.0
                note = f"  [{res.status}: {failure_reason(where, src.name, res.error or '')}]" \
                    if res.status != "ok" else ""
                echo(f"[{k}/{len(todo)}] {res.name}: {res.frames} frames, {res.tracks} tracks, "
                     f"{fps:.1f} fps -> {res.outputs[0]}{note}")
        else:
            why = failure_reason(where, src.name, reason or "failed")
            batch.failures.append((where, why))
            summary.record(failure=(where, why))
            if not quiet:
                echo(f"[{k}/{len(todo)}] {src.name}: FAILED: {why}")

    runner = runner or LocalRunner(workers)
    summary.head["runner"] = runner.describe()
    job = BatchJob(spec, detector, config, out_dir, opts, quiet, echo)
    batch.interrupted = runner.run(job, todo, done)
    return batch
