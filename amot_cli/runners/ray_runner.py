"""``amot track ... --ray [auto|ADDRESS]``: one Ray task per sequence on an existing cluster.

Needs ``pip install "amot[ray]"`` on the driver and on every node (same amot version). Each
task asks for ``num_cpus = --threads`` (default 1) and runs the one per-sequence function,
:func:`amot_cli.pipeline.track_sequence`, into a node-local temporary folder; it returns the
result and the bytes of ``<seq>.txt`` / ``<seq>.mp4``, which the driver writes atomically into
the output folder (the same files, byte for byte, as a local run with the same ``--threads``
and package versions). What is shipped: see :mod:`amot_cli.runners.shipping`.

Faults: a worker process or node that dies mid-sequence makes Ray run the task again
(``max_retries``, :data:`MAX_RETRIES`); a new attempt starts the sequence from its first frame.
``attempt`` in the summary counts the attempts whose start reached the progress actor: the
start is sent without waiting (a task blocked in ``ray.get`` lends its CPU away), so a worker
killed within moments of starting can go uncounted.
A source that fails is reported as in a local run. A stop signal cancels the outstanding
tasks; ``summary.json`` already holds every finished sequence, so ``--resume`` continues.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import amot_cli
from amot_cli import signals
from amot_cli.errors import AmotError
from amot_cli.io.sources import FrameSource
from amot_cli.pipeline import SequenceResult, TrackOptions
from amot_cli.progress import ProgressLine, format_eta
from amot_cli.runners import BatchJob, DoneFn, frames_to_track, track_one
from amot_cli.runners.shipping import (ModelBlob, fingerprint, pack_source, ship_limit_bytes, unpack_source,
                                       visible_here)
from amot_cli.tracking.config import TrackerConfig

MAX_RETRIES = 3           # task re-runs after its worker process or node died
PROGRESS_EVERY_S = 0.5    # how often a task reports its frame count, and the driver redraws
CONNECT_TIMEOUT_S = 5.0   # a Ray head must accept a TCP connection within this
CANCEL_WAIT_S = 10.0      # after a stop signal: how long cancelled tasks get to clean up
_NEED_SOURCE = "need-source"
_detectors: dict[tuple, object] = {}  # per worker process: the detector of each (model, settings)


def import_ray():
    """The ``ray`` module, or a one-line AmotError telling how to install it."""
    try:
        import ray
    except ImportError:
        raise AmotError("--ray needs Ray: pip install 'amot[ray]' (on the driver and every node)") from None
    return ray


def _detector(blob: ModelBlob, settings: dict):
    """This worker process's detector for ``blob`` and the spec ``settings`` (built once)."""
    from amot_cli.batch import DetectorSpec

    key = (blob.sha256, tuple(sorted((k, repr(v)) for k, v in settings.items())))
    if key not in _detectors:
        spec = DetectorSpec(**{**settings, "model": str(blob.materialize())})
        _detectors[key] = spec.build()
    return _detectors[key]


def _scratch_dir(name: str) -> Path:
    """A new node-local folder ``$TMPDIR/amot-ray/<pid>-<name>-XXXX`` for one attempt; folders
    left by worker processes that no longer exist (killed mid-sequence) are removed first."""
    base = Path(tempfile.gettempdir()) / "amot-ray"
    base.mkdir(parents=True, exist_ok=True)
    for entry in base.iterdir():
        pid = entry.name.split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(entry, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-{name}-", dir=base))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _task(blob: ModelBlob, settings: dict, config: dict, source: FrameSource, expected: tuple,
          shipped: list[bytes] | None, opts: TrackOptions, progress, version: str) -> dict:
    """One sequence on a worker; see the module docstring. Returns a dict with ``kind`` one of
    ``done`` (result, files), ``failed`` (reason) or ``need-source`` (this node lacks the files)."""
    import ray

    node = ray.get_runtime_context().get_node_id()[:8]
    ip = ray.util.get_node_ip_address()
    where = {"node": f"{ip}/{node}", "pid": os.getpid()}
    if version != amot_cli.__version__:
        return {"kind": "failed", **where, "reason": f"the Ray worker at {ip} has amot {amot_cli.__version__}, "
                f"the driver {version}"}
    # No ray.get before the work: a task blocked in ray.get lends its CPUs to another task,
    # which would run more sequences at once than the cluster has CPUs for.
    work = _scratch_dir(source.name)
    where["shipped"] = shipped is not None
    try:
        if shipped is not None:
            source = unpack_source(source, shipped, work / "source")
        elif not visible_here(source, expected):
            return {"kind": _NEED_SOURCE, **where}
        progress.begin.remote(source.name)
        last = [0.0]

        def report(frames: int, elapsed_s: float) -> None:
            now = time.monotonic()
            if now - last[0] >= PROGRESS_EVERY_S:
                last[0] = now
                progress.update.remote(source.name, frames)

        detector = _detector(blob, settings)
        out = work / "out"
        out.mkdir()
        res, reason = track_one(source, detector, TrackerConfig.from_dict(config), out, opts, progress=report)
        # the actor runs one caller's calls in order: this answer counts this attempt's begin
        where["attempt"] = ray.get(progress.finish.remote(source.name, res.frames if res else 0))
        if res is None:
            return {"kind": "failed", **where, "reason": reason}
        files = {Path(p).name: Path(p).read_bytes() for p in res.outputs}
        return {"kind": "done", **where, "result": res, "files": files}
    finally:
        shutil.rmtree(work, ignore_errors=True)


class _Progress:
    """Actor: attempts per sequence and the frames each running attempt has tracked."""

    def __init__(self) -> None:
        self.attempts: dict[str, int] = {}
        self.frames: dict[str, int] = {}

    def begin(self, name: str) -> None:
        self.attempts[name] = self.attempts.get(name, 0) + 1
        self.frames[name] = 0

    def update(self, name: str, frames: int) -> None:
        self.frames[name] = frames

    def finish(self, name: str, frames: int) -> int:
        """The last report of an attempt; returns how many attempts the sequence has had."""
        self.frames[name] = frames
        return self.attempts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        return dict(self.frames)


@dataclass
class RayRunner:
    """Runs a batch on the Ray cluster at ``address`` ("auto": the one this machine belongs to)."""

    address: str = "auto"
    info: dict = field(default_factory=dict)

    def connect(self) -> None:
        """Join the cluster (one-line AmotError if there is none); fills :attr:`info`."""
        ray = import_ray()
        if not ray.is_initialized():
            _check_reachable(self.address)
            try:
                with _quiet_stderr():  # the core worker's start-up log lines (errors raise)
                    ray.init(address=self.address, logging_level=logging.ERROR, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise AmotError(f"--ray {self.address}: cannot join a Ray cluster ({first[:200]}); "
                                "start one with `ray start --head`") from None
            signals.reinstall()  # Ray's core worker replaced the SIGTERM handler
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        self.info = {"name": "ray", "address": self.address, "nodes": len(nodes),
                     "cpus": int(ray.cluster_resources().get("CPU", 0)),
                     "max_node_cpus": int(max((n["Resources"].get("CPU", 0) for n in nodes), default=0))}

    def describe(self) -> dict:
        return {k: v for k, v in self.info.items() if k != "max_node_cpus"}

    def run(self, job: BatchJob, todo: list[FrameSource], done: DoneFn) -> bool:
        ray = import_ray()
        if not self.info:
            self.connect()
        threads = job.spec.threads or 1
        if threads > self.info["max_node_cpus"]:
            raise AmotError(f"--threads {threads}: no Ray node has that many CPUs "
                            f"(the largest has {self.info['max_node_cpus']})")
        settings = {k: v for k, v in dataclasses.asdict(job.spec).items() if k != "model"}
        blob_ref = ray.put(ModelBlob.read(job.detector.path))
        progress = ray.remote(num_cpus=0)(_Progress).remote()
        task = ray.remote(_task)
        config = job.config.to_dict()
        pending: dict = {}

        def submit(src: FrameSource, shipped=None) -> None:
            try:
                expected = fingerprint(src)
            except OSError as exc:
                done(src, None, f"{src.location}: cannot read ({exc.strerror or exc})", {})
                return
            ref = task.options(name=f"amot track {src.name}", num_cpus=threads, max_retries=MAX_RETRIES,
                               retry_exceptions=False).remote(
                blob_ref, settings, config, src, expected, shipped, job.opts, progress, amot_cli.__version__)
            pending[ref] = src

        for src in todo:
            submit(src)
        totals = {s.name: frames_to_track(s, job.opts) or 0 for s in todo}
        finished_frames = finished = 0
        bar = ProgressLine(enabled=not job.quiet)
        t0 = time.monotonic()
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=PROGRESS_EVERY_S)
                for ref in ready:
                    src = pending.pop(ref)
                    finished_frames += self._collect(ray, ref, src, job, done, submit)
                    finished += src.name not in {s.name for s in pending.values()}  # not re-sent
                if not bar.enabled:
                    continue
                now_frames = ray.get(progress.snapshot.remote(), timeout=10)
                running = sum(now_frames.get(s.name, 0) for s in pending.values())
                elapsed = time.monotonic() - t0
                fps = (finished_frames + running) / elapsed if elapsed > 0 else 0.0
                left = sum(totals[s.name] for s in pending.values()) - running
                eta = f" ETA {format_eta(left / fps)}" if fps > 0 and left > 0 else ""
                bar.show(f"ray: {finished}/{len(todo)} sequences, {fps:.1f} frames/s over "
                         f"{self.info['cpus']} CPUs on {self.info['nodes']} node(s){eta}")
        except KeyboardInterrupt:
            for ref in pending:  # KeyboardInterrupt in the task: it removes its partial files
                ray.cancel(ref, force=False)
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_WAIT_S)
            for ref, src in pending.items():
                out = _result(ray, ref) if ref in ready else None
                if out is not None and out["kind"] == "done":  # it finished before the cancel
                    self._handle(out, src, job, done, submit)
                else:
                    done(src, None, "interrupted", {})
            return True
        finally:
            bar.end()
            ray.shutdown()
        return False

    def _collect(self, ray, ref, src: FrameSource, job: BatchJob, done: DoneFn, submit) -> int:
        """Handle one finished task; returns the frames it tracked."""
        try:
            out = ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - the task died more than MAX_RETRIES times
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            done(src, None, f"Ray task failed: {first[:300]}", {})
            return 0
        return self._handle(out, src, job, done, submit)

    def _handle(self, out: dict, src: FrameSource, job: BatchJob, done: DoneFn, submit) -> int:
        """Ship the source, report a failure, or write the outputs of a finished sequence."""
        ray = import_ray()
        notes = {"ray": {k: out[k] for k in ("node", "attempt", "shipped") if k in out}}
        if out["kind"] == _NEED_SOURCE:
            try:
                shipped = pack_source(src, ship_limit_bytes())
            except (AmotError, OSError) as exc:
                done(src, None, str(exc), notes)
                return 0
            submit(src, ray.put(shipped))
            return 0
        if out["kind"] == "failed":
            done(src, None, out["reason"], notes)
            return 0
        res: SequenceResult = out["result"]
        res.source = src.location
        res.outputs = []
        for name in sorted(out["files"], key=lambda n: not n.endswith(".txt")):  # <seq>.txt first
            target = job.out_dir / name
            _atomic_write_bytes(target, out["files"][name])
            res.outputs.append(str(target))
        done(src, res, None, notes)
        return res.frames


def _check_reachable(address: str) -> None:
    """A one-line AmotError unless a Ray head answers at ``address`` (Ray itself would retry a
    missing one for ever); "local", which would start a new Ray instance, is refused."""
    if address == "local":
        raise AmotError("--ray local would start a new Ray instance; start a cluster with "
                        "`ray start --head` and pass --ray auto or --ray HOST:PORT")
    target: str | None = address[len("ray://"):] if address.startswith("ray://") else address
    if not address.startswith("ray://"):
        try:  # "auto": the cluster this machine joined (what ray.init reads), as host:port
            from ray._private.services import canonicalize_bootstrap_address

            with _quiet_stderr():
                target = canonicalize_bootstrap_address(address)
        except ImportError:
            target = None if address == "auto" else address
        except ConnectionError:  # "auto" and no cluster recorded on this machine
            target = None
        except Exception as exc:  # noqa: BLE001 - Ray's own parsing errors
            raise AmotError(f"--ray {address}: {str(exc).splitlines()[0][:200]}") from None
        if target is None:
            raise AmotError("--ray auto: no running Ray cluster found on this machine; start one with "
                            "`ray start --head`, or pass --ray HOST:PORT")
    host, _, port = target.rpartition(":")
    if not port.isdigit():
        raise AmotError(f"--ray {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise AmotError(f"--ray {address}: no Ray cluster answers at {target} "
                        f"({exc.strerror or type(exc).__name__})") from None


def _result(ray, ref) -> dict | None:
    """A finished task's answer, or None if it raised (cancelled, or died too often)."""
    try:
        return ray.get(ref, timeout=CANCEL_WAIT_S)
    except Exception:  # noqa: BLE001
        return None


@contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 to /dev/null within the block (C++ code writes there directly)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    """``data`` into a hidden temporary file beside ``path``, then renamed over it."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
