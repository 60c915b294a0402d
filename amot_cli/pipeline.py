"""Track one sequence end to end: decode -> detect -> associate -> write.

Four stages overlap in threads joined by bounded queues: a reader decodes and letterboxes
frames ahead, a network thread runs the model on them, the main thread decodes the heads and
runs the tracker (frame t's while the network works on t+1; onnxruntime, OpenCV and BLAS
release the GIL), and a writer thread draws and encodes the annotated video. Outputs are written under temporary
names and renamed when complete; an interrupted sequence leaves nothing behind, and a source
that breaks mid-way keeps what was tracked up to the broken frame.
"""
from __future__ import annotations

import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.errors import AmotError
from amot_cli.io.draw import Annotator
from amot_cli.io.frame_sink import FrameSink
from amot_cli.io.mot_text import MotTable, write_mot, write_visdrone
from amot_cli.io.sources import FrameReadError, FrameSource
from amot_cli.io.video_writer import H264Writer
from amot_cli.signals import POLL_S, polled, raise_if_stopped, signal_name
from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.tracker import Tracker

STAGES = ("decode", "preprocess", "network", "decode_heads", "association", "draw", "encode")
_END = object()
#: niceness added to the decode and encode threads (and the ffmpeg encoder they start), Linux only
BACKGROUND_NICENESS = 5
#: seconds without an encoded frame after which a finishing video writer gives up
ENCODER_STALL_S = 60.0


def yield_to_network(increment: int = BACKGROUND_NICENESS) -> None:
    """Lower the calling thread's CPU priority by ``increment`` (Linux: nice values are per
    thread; threads and processes it starts inherit it); a no-op elsewhere or when refused.

    Why: onnxruntime's intra-op pool uses about 1.5 of 2 cores and stalls whenever one of its
    threads waits for a core; frame decoding, letterboxing and video encoding are not on the
    critical path (the reader runs frames ahead), so they should mostly take the cycles the
    network leaves (``benchmarks/speed.py`` measures the effect). 5, not more: another busy
    process at normal priority must not starve the decoder (at nice 5 it still gets about a
    quarter of a contended core, more than the ~15 % it needs at 25 FPS). The main thread
    (head decoding + association) stays at normal priority: it is on the critical path, and an
    unprivileged process could not raise its priority back afterwards.
    """
    if not sys.platform.startswith("linux") or increment <= 0:
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
    except OSError:
        pass


@dataclass
class TrackOptions:
    """Per-sequence output options."""

    save_video: bool = True
    fmt: str = "mot"            # "mot" or "visdrone" result text
    frame_stride: int = 1       # track frames 1, 1+N, 1+2N, ...
    max_frames: int | None = None
    tail_len: int = 20
    crf: int = 23
    x264_preset: str = "veryfast"   # libx264 speed/size trade-off of the annotated video
    jsonl: str | None = None    # append one JSON object per tracked frame here ("-": stdout)


@dataclass
class SequenceResult:
    """What happened to one sequence; ``rows`` is the written result table."""

    name: str
    source: str
    kind: str
    status: str = "ok"                 # ok | partial (source broke mid-way) | failed | interrupted
    #                                    | stopped (a live source ended by a stop signal)
    error: str | None = None
    broke_at_frame: int | None = None
    frames: int = 0
    tracks: int = 0
    wall_s: float = 0.0
    stage_ms: dict[str, float] = field(default_factory=dict)        # mean ms per frame
    association_ms: dict[str, float] = field(default_factory=dict)  # tracker steps, mean ms
    outputs: list[str] = field(default_factory=list)
    tracked_frames: list[int] = field(default_factory=list)
    rows: MotTable | None = None
    source_stats: dict = field(default_factory=dict)  # FrameSource.stats(): a stream's drops

    def to_dict(self) -> dict:
        fps = {k: round(1000.0 / v, 1) for k, v in self.stage_ms.items() if v > 0}
        return {"name": self.name, "source": self.source, "kind": self.kind, "status": self.status,
                "error": self.error, "broke_at_frame": self.broke_at_frame, "frames": self.frames,
                "tracks": self.tracks, "wall_s": round(self.wall_s, 3),
                "fps_end_to_end": round(self.frames / self.wall_s, 2) if self.wall_s > 0 else None,
                "stage_ms": {k: round(v, 3) for k, v in self.stage_ms.items()}, "stage_fps": fps,
                "association_ms": {k: round(v, 3) for k, v in self.association_ms.items()},
                "outputs": self.outputs, **({"source_stats": self.source_stats} if self.source_stats else {})}


class _Reader(threading.Thread):
    """Decodes and pre-processes frames ahead into a bounded queue: items
    (frame_number, image, (input tensor, letterbox), decode_s, preprocess_s)."""

    def __init__(self, source: FrameSource, opts: TrackOptions, stop: threading.Event,
                 prepare: Callable[[np.ndarray], tuple]) -> None:
        super().__init__(daemon=True, name=f"decode-{source.name}")
        self.source, self.opts, self.stop, self.prepare = source, opts, stop, prepare
        self.out: queue.Queue = queue.Queue(maxsize=source.read_ahead)

    def _put(self, item: object) -> bool:
        return _put_until(self.out, item, self.stop.is_set)

    def run(self) -> None:
        yield_to_network()   # before frames() opens the decoder: its threads inherit the priority
        frames = self.source.frames(max_frames=self.opts.max_frames, stride=self.opts.frame_stride)
        try:
            while not self.stop.is_set():
                t0 = time.perf_counter()
                try:
                    number, image = next(frames)
                except StopIteration:
                    break
                t1 = time.perf_counter()
                prepared = self.prepare(image)
                if not self._put((number, image, prepared, t1 - t0, time.perf_counter() - t1)):
                    break
        except Exception as exc:  # noqa: BLE001 - handed to the main thread
            self._put(exc)
        finally:
            frames.close()
            self._put(_END)


class _Network(threading.Thread):
    """Runs the network on the reader's items in its own thread, so that frame t+1's network
    overlaps frame t's head decoding and association on the main thread. Items gain
    (outputs, network_s); read errors, exceptions and the end mark pass through in order."""

    def __init__(self, upstream: queue.Queue, stop: threading.Event,
                 run: Callable[[np.ndarray], dict]) -> None:
        super().__init__(daemon=True, name="network")
        self.upstream, self.stop, self.run_network = upstream, stop, run
        self.out: queue.Queue = queue.Queue(maxsize=1)   # one frame ahead: overlap, little latency

    def _put(self, item: object) -> bool:
        return _put_until(self.out, item, self.stop.is_set)

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                item = self.upstream.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(item, tuple):
                try:
                    t0 = time.perf_counter()
                    outputs = self.run_network(item[2][0])
                    item = (*item, outputs, time.perf_counter() - t0)
                except BaseException as exc:  # noqa: BLE001 - handed to the main thread
                    item = exc
            if not self._put(item) or item is _END or (isinstance(item, BaseException)
                                                       and not isinstance(item, FrameReadError)):
                return


def _get_polling(q: queue.Queue) -> object:
    """``q.get()`` for the main thread inside :func:`~amot_cli.signals.polled`: waits in short
    slices and raises a recorded stop signal between them."""
    while True:
        try:
            return q.get(timeout=POLL_S)
        except queue.Empty:
            raise_if_stopped()


def _put_until(q: queue.Queue, item: object, give_up: Callable[[], object]) -> bool:
    """``q.put(item)`` in :data:`POLL_S` slices; False once ``give_up()`` is true (a worker
    thread: its stop event is set), which may also raise (the main thread: a stop signal)."""
    while True:
        try:
            q.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            if give_up():
                return False


class _Writer(threading.Thread):
    """Draws and encodes annotated frames from a bounded queue."""

    def __init__(self, path: Path, fps: float, opts: TrackOptions) -> None:
        super().__init__(daemon=True, name=f"encode-{path.stem}")
        self.video = H264Writer(path, fps, crf=opts.crf, preset=opts.x264_preset)
        self.annotator = Annotator(opts.tail_len)
        self.inbox: queue.Queue = queue.Queue(maxsize=6)
        self.error: BaseException | None = None
        self.draw_s = self.encode_s = 0.0

    def start_encoder(self, width: int, height: int) -> None:
        """Start ffmpeg from a short-lived thread of lowered priority (the encoder process
        inherits it); the caller waits, so the fork never overlaps its own NumPy/BLAS work."""
        def spawn() -> None:
            yield_to_network()
            try:
                self.video.open(width, height)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
                failed.append(exc)
        failed: list[BaseException] = []
        t = threading.Thread(target=spawn, name="start-ffmpeg", daemon=True)
        t.start()
        try:
            t.join()
        finally:   # a signal during the join: let the spawn finish so abort() sees the encoder
            while t.is_alive():
                t.join(0.05)
        if failed:
            raise failed[0]

    def run(self) -> None:
        yield_to_network()
        while True:
            item = self.inbox.get()
            if item is _END:
                return
            if self.error is not None:
                continue
            image, tracked, number = item
            try:
                t0 = time.perf_counter()
                self.annotator.draw(image, tracked.ids, tracked.boxes_xyxy, tracked.classes, number)
                t1 = time.perf_counter()
                self.video.write(image)
                self.draw_s += t1 - t0
                self.encode_s += time.perf_counter() - t1
            except BaseException as exc:  # noqa: BLE001 - reported by finish()
                self.error = self.error or exc   # the first cause (finish() may have named a stall)

    def finish(self, keep: bool) -> None:
        """Drain the queue and finish (``keep``) or delete the video. Bounded: if the encoder
        takes no frame for :data:`ENCODER_STALL_S`, it is killed and the video is not kept (the
        stop path of a stream must end; a second Ctrl-C is ignored while it runs)."""
        progress = [self.video.frames, time.monotonic()]

        def stalled() -> bool:
            if self.video.frames != progress[0]:
                progress[:] = [self.video.frames, time.monotonic()]
            return time.monotonic() - progress[1] > ENCODER_STALL_S

        while True:
            try:
                self.inbox.put(_END, timeout=0.5)
                break
            except queue.Full:
                if stalled():
                    break
        while self.is_alive() and not stalled():
            self.join(0.5)
        if self.is_alive():   # ffmpeg stopped reading: kill it, which unblocks the thread
            self.error = self.error or AmotError(f"the encoder took no frame for {ENCODER_STALL_S:.0f} s")
            self.video.abort()
            try:   # the thread now skips what is queued; the end mark lets it return
                self.inbox.put(_END, timeout=5.0)
            except queue.Full:
                pass
            self.join(5.0)
        if keep and self.error is None:
            self.video.close()
        else:
            self.video.abort()
        if keep and self.error is not None:
            raise AmotError(f"video encoding failed: {self.error}")


def _rows(frames: list[np.ndarray], ids: list[np.ndarray], boxes: list[np.ndarray],
          scores: list[np.ndarray], classes: list[np.ndarray]) -> MotTable:
    if not ids:
        return MotTable.empty()
    xyxy = np.concatenate(boxes).astype(np.float64)
    n = len(xyxy)
    return MotTable(np.concatenate(frames).astype(np.int32), np.concatenate(ids).astype(np.int32),
                    np.c_[xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], np.concatenate(scores).astype(np.float32),
                    np.concatenate(classes).astype(np.int32), np.full(n, -1, np.float32))


def effective_config(config: TrackerConfig, detector: OnnxDetector) -> TrackerConfig:
    """The tracker config ``detector`` supports: :meth:`TrackerConfig.motion_only` when its
    model has no ``id`` map (AMC, MTC and the appearance term need one), else ``config``."""
    return config if detector.has_appearance or not config.appearance else config.motion_only()


def track_sequence(source: FrameSource, detector: OnnxDetector, config: TrackerConfig, out_dir: Path,
                   opts: TrackOptions, progress: Callable[[int, float], None] | None = None) -> SequenceResult:
    """Track ``source`` into ``out_dir``/<name>.txt (+ .mp4). KeyboardInterrupt propagates after
    removing partial outputs, except for a live source, whose outputs are finished and kept
    (status "stopped"): a stream is ended by stopping it. A model without an ``id`` map tracks
    motion-only (:func:`effective_config`)."""
    res = SequenceResult(source.name, source.location, source.kind)
    config = effective_config(config, detector)
    tracker = Tracker(config, frame_rate=source.fps / opts.frame_stride)
    stop = threading.Event()
    reader = _Reader(source, opts, stop, detector.preprocess)
    network = _Network(reader.out, stop, detector.run)
    writer = _Writer(out_dir / f"{source.name}.mp4", source.fps / opts.frame_stride, opts) if opts.save_video else None
    totals = dict.fromkeys(STAGES, 0.0)
    assoc: dict[str, float] = {}
    cols: tuple[list, list, list, list, list] = ([], [], [], [], [])
    t_start = time.perf_counter()
    reader.start()
    network.start()
    if writer is not None:
        writer.start()
    sink = FrameSink.open(source, out_dir, opts)
    try:
        with polled():   # a stop signal raises between frames, never inside a queue's lock
            while True:
                raise_if_stopped()
                item = _get_polling(network.out)
                if item is _END:
                    break
                if isinstance(item, FrameReadError):
                    res.status, res.broke_at_frame, res.error = "partial", item.frame, str(item)
                    continue
                if isinstance(item, BaseException):
                    raise item
                number, image, (tensor, lb), decode_s, preprocess_s, outputs, network_s = item
                if writer is not None and res.frames == 0:
                    writer.video.fps = source.fps / opts.frame_stride  # a stream knows it once opened
                    writer.start_encoder(image.shape[1], image.shape[0])  # fork outside BLAS calls
                t2 = time.perf_counter()
                dets, reid = detector.decode(outputs, lb, image.shape[:2])
                t3 = time.perf_counter()
                tracked = tracker.update(dets, reid, image.shape[:2])
                t4 = time.perf_counter()
                for k, v in zip(("decode", "preprocess", "network", "decode_heads", "association"),
                                (decode_s, preprocess_s, network_s, t3 - t2, t4 - t3)):
                    totals[k] += v
                for k, v in tracker.last_timings.items():
                    assoc[k] = assoc.get(k, 0.0) + v
                if writer is not None:   # the one stop point of a frame: before it counts anywhere
                    _put_until(writer.inbox, (image, tracked, number), raise_if_stopped)
                m = len(tracked)
                for col, val in zip(cols, (np.full(m, number), tracked.ids, tracked.boxes_xyxy, tracked.scores,
                                           tracked.classes)):
                    col.append(val)
                res.frames += 1
                res.tracked_frames.append(number)
                if sink is not None:
                    sink.frame(number, tracked)
                if progress is not None:
                    progress(res.frames, time.perf_counter() - t_start)
        if res.frames == 0:
            raise AmotError(res.error or f"{source.location}: no frame could be read")
    except BaseException as exc:
        if not (source.live and isinstance(exc, KeyboardInterrupt) and res.frames > 0):
            stop.set()
            if writer is not None:
                writer.finish(keep=False)
            raise
        # a stream ends when the user stops it: keep what was tracked, finish the video
        res.status, res.error = "stopped", f"stopped by {signal_name()}"
        # without amot's handler (the Python API), Python's own KeyboardInterrupt may have come
        # between two appends
        n = min(len(c) for c in cols)
        cols = tuple(c[:n] for c in cols)  # type: ignore[assignment]
    finally:
        stop.set()
        network.join(timeout=5)
        reader.join(timeout=5)
        if sink is not None:
            sink.close()
    if writer is not None:
        writer.finish(keep=True)
        totals["draw"], totals["encode"] = writer.draw_s, writer.encode_s
        res.outputs.append(str(writer.video.path))
    table = _rows(*cols)
    txt = out_dir / f"{source.name}.txt"
    (write_visdrone if opts.fmt == "visdrone" else write_mot)(txt, table)
    res.outputs.insert(0, str(txt))
    res.rows = table
    res.tracks = int(len(np.unique(table.ids)))
    res.wall_s = time.perf_counter() - t_start
    stages = STAGES if writer is not None else STAGES[:5]
    res.stage_ms = {k: 1000.0 * totals[k] / res.frames for k in stages}
    res.association_ms = {k: 1000.0 * v / res.frames for k, v in assoc.items()}
    res.source_stats = source.stats()
    return res
