"""Run ``amot track`` over many sources: output folder, resume, parallel workers, summary, eval.

``summary.json`` (written atomically after every sequence) records per sequence the status,
frames, tracks, per-stage timings and outputs, plus the model and the tracker config. A broken
source is recorded and the batch goes on; the caller reports failures at the end.
"""
from __future__ import annotations

import concurrent.futures as cf
import datetime as dt
import json
import multiprocessing as mp
import os
from dataclasses import dataclass, field
from pathlib import Path

from amot_cli import __version__
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.errors import AmotError
from amot_cli.io.mot_text import atomic_write_text
from amot_cli.io.sources import FrameSource
from amot_cli.pipeline import SequenceResult, TrackOptions, track_sequence
from amot_cli.progress import ProgressLine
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

    def complete(self, source: FrameSource, out_dir: Path, opts: TrackOptions) -> bool:
        entry = self.sequences.get(source.name)
        if not entry or entry.get("status") != "ok":
            return False
        need = [out_dir / f"{source.name}.txt"] + ([out_dir / f"{source.name}.mp4"] if opts.save_video else [])
        return all(p.is_file() for p in need)

    def record(self, result: SequenceResult | None = None, failure: tuple[str, str] | None = None) -> None:
        if result is not None:
            self.sequences[result.name] = result.to_dict()
        if failure is not None:
            self.failures.append({"source": failure[0], "error": failure[1]})
        data = {**self.head, "sequences": sorted(self.sequences.values(), key=lambda s: s["name"]),
                "failures": self.failures}
        atomic_write_text(self.path, json.dumps(data, indent=2, default=str) + "\n")


def _worker(spec: DetectorSpec, config: dict, source: FrameSource, out_dir: str, opts: TrackOptions):
    """Process-pool entry: returns (result, None) or (None, reason)."""
    try:
        det = spec.build()
        return track_sequence(source, det, TrackerConfig.from_dict(config), Path(out_dir), opts), None
    except AmotError as exc:
        return None, str(exc)
    except KeyboardInterrupt:
        return None, "interrupted"
    except Exception as exc:  # noqa: BLE001 - one broken source must not end the batch
        return None, f"{type(exc).__name__}: {exc}"


def run_batch(sources: list[FrameSource], spec: DetectorSpec, detector: OnnxDetector, config: TrackerConfig,
              out_dir: Path, opts: TrackOptions, workers: int = 1, resume: bool = False,
              quiet: bool = False, echo=print) -> BatchResult:
    """Track every source; returns what happened to each (failures do not raise)."""
    summary = Summary(out_dir, spec, detector, config, opts, resume)
    batch = BatchResult()
    todo = []
    for src in sources:
        if resume and summary.complete(src, out_dir, opts):
            batch.skipped.append(src.name)
        else:
            todo.append(src)
    if batch.skipped and not quiet:
        echo(f"resume: skipping {len(batch.skipped)} complete sequence(s)")

    def done(src: FrameSource, res: SequenceResult | None, reason: str | None, k: int) -> None:
        if res is not None:
            batch.results.append(res)
            summary.record(res)
            if res.status != "ok":
                batch.failures.append((str(src.path), res.error or res.status))
            if not quiet:
                fps = res.frames / res.wall_s if res.wall_s else 0.0
                note = f"  [{res.status}: {res.error}]" if res.status != "ok" else ""
                echo(f"[{k}/{len(todo)}] {res.name}: {res.frames} frames, {res.tracks} tracks, "
                     f"{fps:.1f} fps -> {res.outputs[0]}{note}")
        else:
            batch.failures.append((str(src.path), reason or "failed"))
            summary.record(failure=(str(src.path), reason or "failed"))
            if not quiet:
                echo(f"[{k}/{len(todo)}] {src.name}: FAILED: {reason}")

    if workers > 1 and len(todo) > 1:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
            futures = {pool.submit(_worker, spec, config.to_dict(), s, str(out_dir), opts): s for s in todo}
            try:
                for k, fut in enumerate(cf.as_completed(futures), 1):
                    res, reason = fut.result()
                    done(futures[fut], res, reason, k)
            except KeyboardInterrupt:
                batch.interrupted = True
                pool.shutdown(wait=True, cancel_futures=True)
        return batch

    def frames_of(src: FrameSource) -> int | None:
        if src.num_frames is None:
            return None
        n = -(-src.num_frames // opts.frame_stride)
        return min(n, opts.max_frames) if opts.max_frames else n

    bar = ProgressLine(enabled=not quiet)
    batch_total = sum(frames_of(s) or 0 for s in todo) if len(todo) > 1 else 0
    batch_done = 0
    for k, src in enumerate(todo, 1):
        total = frames_of(src)
        bar.start(f"[{k}/{len(todo)}] {src.name}", total, batch_done, batch_total)
        batch_done += total or 0
        try:
            res = track_sequence(src, detector, config, out_dir, opts, progress=bar.update)
            bar.end()
            done(src, res, None, k)
        except KeyboardInterrupt:
            bar.end()
            batch.interrupted = True
            summary.record(failure=(str(src.path), "interrupted"))
            break
        except AmotError as exc:
            bar.end()
            done(src, None, str(exc), k)
        except Exception as exc:  # noqa: BLE001 - keep going past one broken source
            bar.end()
            done(src, None, f"{type(exc).__name__}: {exc}", k)
    return batch
