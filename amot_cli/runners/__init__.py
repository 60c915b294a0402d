"""Where the sequences of a batch are tracked: in this process, in a process pool, on Ray.

Every runner calls the one per-sequence function, :func:`amot_cli.pipeline.track_sequence`,
through :func:`track_one`, and hands each outcome to the batch's ``done`` callback, which
records it in ``summary.json``. :mod:`amot_cli.runners.local` runs serially or in a process
pool; :mod:`amot_cli.runners.ray_runner` runs one Ray task per sequence (``amot[ray]``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from amot_cli.errors import AmotError
from amot_cli.io.sources import FrameSource
from amot_cli.pipeline import SequenceResult, TrackOptions, track_sequence
from amot_cli.tracking.config import TrackerConfig

if TYPE_CHECKING:
    from amot_cli.batch import DetectorSpec
    from amot_cli.detect.onnx_model import OnnxDetector

# done(source, result or None, failure reason or None, notes for summary.json)
DoneFn = Callable[[FrameSource, "SequenceResult | None", "str | None", dict], None]


@dataclass
class BatchJob:
    """What a runner needs: how to build the detector (and the driver's own instance), the
    tracker config, where outputs go and how they look."""

    spec: DetectorSpec
    detector: OnnxDetector
    config: TrackerConfig
    out_dir: Path
    opts: TrackOptions
    quiet: bool = False
    echo: Callable[..., None] = field(default=print)


class Runner(Protocol):
    def describe(self) -> dict:
        """What ran the batch, for ``summary.json`` ("runner")."""
        ...

    def run(self, job: BatchJob, todo: list[FrameSource], done: DoneFn) -> bool:
        """Track ``todo``, calling ``done`` once per finished source; True if stopped by a signal."""
        ...


def track_one(source: FrameSource, detector: OnnxDetector, config: TrackerConfig, out_dir: Path,
              opts: TrackOptions, progress: Callable[[int, float], None] | None = None
              ) -> tuple[SequenceResult | None, str | None]:
    """``track_sequence`` with failures as a one-line reason: ``(result, None)`` or
    ``(None, reason)``. KeyboardInterrupt (and :class:`~amot_cli.signals.Stopped`) propagate."""
    try:
        return track_sequence(source, detector, config, out_dir, opts, progress=progress), None
    except AmotError as exc:
        return None, str(exc)
    except Exception as exc:  # noqa: BLE001 - one broken source must not end the batch
        return None, f"{type(exc).__name__}: {exc}"


def frames_to_track(source: FrameSource, opts: TrackOptions) -> int | None:
    """How many frames ``source`` yields under ``opts`` (stride, max frames); None if unknown."""
    if source.num_frames is None:
        return None
    n = -(-source.num_frames // opts.frame_stride)
    return min(n, opts.max_frames) if opts.max_frames else n
