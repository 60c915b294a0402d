"""Run a batch on this machine: one sequence after another, or ``workers`` spawned processes.

A stop signal (Ctrl-C, SIGTERM, SIGHUP) ends the batch the same way in both: the running
sequences remove their partial outputs and report "interrupted", nothing new starts. The
parent forwards SIGTERM to its pool workers; a worker stops on the first signal while it
tracks a sequence and ignores signals while idle (:func:`amot_cli.signals.worker_init`).
"""
from __future__ import annotations

import concurrent.futures as cf
from concurrent.futures.process import BrokenProcessPool
import multiprocessing as mp
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from amot_cli.io.sources import FrameSource
from amot_cli.pipeline import SequenceResult, TrackOptions
from amot_cli.progress import ProgressLine
from amot_cli.runners import BatchJob, DoneFn, frames_to_track, track_one
from amot_cli.signals import POLL_S, polled, raise_if_stopped, stop_on_signals, worker_init
from amot_cli.tracking.config import TrackerConfig

if TYPE_CHECKING:
    from amot_cli.batch import DetectorSpec


def _pool_task(spec: DetectorSpec, config: dict, source: FrameSource, out_dir: str, opts: TrackOptions
               ) -> tuple[SequenceResult | None, str | None]:
    """Process-pool entry: ``(result, None)`` or ``(None, reason)``."""
    try:
        with stop_on_signals():  # only while a task runs: an idle worker is shut down by the pool
            return track_one(source, spec.build(), TrackerConfig.from_dict(config), Path(out_dir), opts)
    except KeyboardInterrupt:
        return None, "interrupted"
    except Exception as exc:  # noqa: BLE001 - building the detector failed in the child
        return None, f"{type(exc).__name__}: {exc}"


@dataclass
class LocalRunner:
    """``workers`` > 1 tracks that many sequences at once in spawned processes."""

    workers: int = 1

    def describe(self) -> dict:
        return {"name": "local", "workers": self.workers}

    def run(self, job: BatchJob, todo: list[FrameSource], done: DoneFn) -> bool:
        if self.workers > 1 and len(todo) > 1:
            return self._pool(job, todo, done)
        return self._serial(job, todo, done)

    def _serial(self, job: BatchJob, todo: list[FrameSource], done: DoneFn) -> bool:
        bar = ProgressLine(enabled=not job.quiet)
        batch_total = sum(frames_to_track(s, job.opts) or 0 for s in todo) if len(todo) > 1 else 0
        batch_done = 0
        for k, src in enumerate(todo, 1):
            total = frames_to_track(src, job.opts)
            bar.start(f"[{k}/{len(todo)}] {src.name}", total, batch_done, batch_total)
            batch_done += total or 0
            try:
                res, reason = track_one(src, job.detector, job.config, job.out_dir, job.opts,
                                        progress=bar.update)
            except KeyboardInterrupt:
                bar.end()
                done(src, None, "interrupted", {})
                return True
            bar.end()
            done(src, res, reason, {})
            if res is not None and res.status == "stopped":  # a live source ended by a signal
                return True
        return False

    def _pool(self, job: BatchJob, todo: list[FrameSource], done: DoneFn) -> bool:
        ctx = mp.get_context("spawn")
        pool = cf.ProcessPoolExecutor(max_workers=min(self.workers, len(todo)), mp_context=ctx,
                                      initializer=worker_init)
        futures = {pool.submit(_pool_task, job.spec, job.config.to_dict(), s, str(job.out_dir), job.opts): s
                   for s in todo}
        reported: set[cf.Future] = set()
        pending = set(futures)
        try:
            # a stop signal raises between two waits, not inside the futures' locks (signals.polled)
            with polled():
                while pending:
                    raise_if_stopped()
                    finished, pending = cf.wait(pending, timeout=POLL_S, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        reported.add(fut)
                        try:
                            res, reason = fut.result()
                        except BrokenProcessPool as exc:  # a worker killed (OOM, signal): each
                            res, reason = None, f"worker process died ({exc})"  # unfinished source fails
                        done(futures[fut], res, reason, {})
                        if res is not None and res.status == "stopped":
                            raise KeyboardInterrupt
            return False
        except KeyboardInterrupt:
            for fut in futures:
                fut.cancel()
            for pid in list(getattr(pool, "_processes", None) or {}):  # running children stop cleanly
                try:
                    os.kill(pid, signal.SIGTERM)
                except OSError:
                    pass
            for fut in futures:  # what the children finished or cleaned up goes into summary.json
                if fut not in reported and not fut.cancelled():
                    try:
                        res, reason = fut.result()
                    except Exception:  # noqa: BLE001 - a child that died
                        res, reason = None, "interrupted"
                    done(futures[fut], res, reason, {})
            return True
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
