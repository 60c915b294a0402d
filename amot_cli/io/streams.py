"""Live sources: network streams (rtsp, rtmp, http(s), udp, rtp, tcp, srt) and camera devices.

A :class:`StreamSource` is a :class:`~amot_cli.io.sources.FrameSource` (``live = True``): the
pipeline tracks it like a file, but a capture thread reads the stream at its own pace into a
queue of at most :attr:`StreamOptions.queue_frames` frames. When the tracker falls behind, the
oldest queued frame is dropped and counted, so latency stays bounded (queue + the pipeline's
one frame read ahead + the frame being tracked) instead of growing without limit. Frame
numbers count every frame received, so dropped frames leave gaps in the numbering and the
numbers keep the stream's own timing.

``--reconnect N``: when the stream cannot be opened or stops delivering frames, it is
reopened up to N times, waiting ``backoff_s``, then twice that, ... (at most
``backoff_max_s``) between tries; the count starts again once frames flow. Opening waits at
most ``open_timeout_s``, a read ``read_timeout_s`` (OpenCV's FFmpeg interrupt callback).

Accepted inputs: ``SCHEME://...`` for the schemes in :data:`STREAM_SCHEMES`, ``/dev/videoN``
(V4L2) and ``camera:N`` (OpenCV device index N).
"""
from __future__ import annotations

import re
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError
from amot_cli.io.sources import FrameReadError, FrameSource, cv2

cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # timeouts are reported by us

STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "rtmps", "http", "https", "udp", "rtp", "tcp", "srt")
_CAMERA = re.compile(r"^(camera:(\d+)|/dev/video\d+)$")
_SCHEME = re.compile(r"^([a-zA-Z][a-zA-Z0-9+.-]*)://")


@dataclass(frozen=True)
class StreamOptions:
    """How a live source is read; times in seconds."""

    reconnect: int = 0          # reopen a failed or dropped stream this many times
    queue_frames: int = 1       # frames waiting for the tracker; older ones are dropped
    open_timeout_s: float = 10.0
    read_timeout_s: float = 5.0
    backoff_s: float = 0.5      # first wait before reopening, doubled each try
    backoff_max_s: float = 8.0


def is_live_input(text: str) -> bool:
    """True for a stream URL with a known scheme, ``/dev/videoN`` or ``camera:N``."""
    m = _SCHEME.match(text)
    return bool(m and m.group(1).lower() in STREAM_SCHEMES) or bool(_CAMERA.match(text))


def stream_name(url: str) -> str:
    """A file-name-safe sequence name: ``udp://127.0.0.1:5000`` -> ``udp-127.0.0.1-5000``."""
    cam = _CAMERA.match(url)
    if cam:
        return f"camera{cam.group(2)}" if cam.group(2) is not None else Path(url).name
    parts = urlsplit(url)
    host = (parts.hostname or "stream") + (f"-{parts.port}" if parts.port else "")
    raw = "-".join(p for p in (parts.scheme, host, parts.path.strip("/")) if p)
    return re.sub(r"[^A-Za-z0-9._-]+", "-", raw).strip("-.") or "stream"


@dataclass
class StreamSource(FrameSource):
    """A live source; ``url`` as given by the user. ``fps`` is the stream's nominal rate once
    it has been opened (30 until then)."""

    url: str = ""
    options: StreamOptions = field(default_factory=StreamOptions)

    live: ClassVar[bool] = True
    read_ahead: ClassVar[int] = 1

    def __post_init__(self) -> None:
        self._capture: _Capture | None = None

    def __getstate__(self) -> dict:  # picklable for process-pool workers: no thread state
        return {**self.__dict__, "_capture": None}

    @property
    def location(self) -> str:
        return self.url

    def stats(self) -> dict:
        c = self._capture
        if c is None:
            return {}
        return {"received": c.received, "dropped": c.dropped, "reconnects": c.reconnects}

    def frame_time(self, frame_no: int) -> float | None:
        c = self._capture
        return None if c is None else c.times.get(frame_no)

    def open_capture(self) -> cv2.VideoCapture:
        """A new OpenCV capture of ``url`` (FFmpeg with timeouts; V4L2 or any backend for cameras)."""
        cam = _CAMERA.match(self.url)
        if cam and cam.group(2) is not None:
            return cv2.VideoCapture(int(cam.group(2)))
        if cam:
            return cv2.VideoCapture(self.url, cv2.CAP_V4L2)
        ms = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(1000 * self.options.open_timeout_s),
              cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(1000 * self.options.read_timeout_s)]
        return cv2.VideoCapture(self.url, cv2.CAP_FFMPEG, ms)

    def frames(self, max_frames: int | None = None, stride: int = 1
               ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """Yield ``(frame_number, BGR uint8 (H, W, 3))`` as they arrive (every ``stride``-th
        received frame, at most ``max_frames``); ends when the stream ends for good.

        Raises :class:`FrameReadError` at frame 1 if no frame ever arrived, and at the first
        frame whose size differs from the first frame's (frames before it are yielded)."""
        if stride < 1:
            raise AmotError(f"stride must be >= 1, not {stride}")
        capture = _Capture(self, stride)
        self._capture = capture
        capture.start()
        yielded = 0
        try:
            while max_frames is None or yielded < max_frames:
                item = capture.next_frame()
                if item is None:
                    break
                yield item
                yielded += 1
            if capture.error is not None:
                raise capture.error
            if capture.received == 0 and (max_frames is None or max_frames > 0):
                raise FrameReadError(self.name, 1, f"{self.url}: no frame received ({capture.ended})")
        finally:
            capture.stop.set()
            capture.join(timeout=self.options.read_timeout_s + 1.0)


class _Capture(threading.Thread):
    """Reads the stream into a bounded deque, newest frames kept, drops counted."""

    def __init__(self, source: StreamSource, stride: int) -> None:
        super().__init__(daemon=True, name=f"capture-{source.name}")
        self.source, self.stride = source, stride
        self.stop = threading.Event()
        self.cond = threading.Condition()
        self.queue: deque[tuple[int, NDArray[np.uint8]]] = deque()
        self.times: OrderedDict[int, float] = OrderedDict()  # frame number -> Unix capture time
        self.received = self.dropped = self.reconnects = 0
        self.ended = "not started"
        self.error: FrameReadError | None = None
        self.finished = False

    def next_frame(self) -> tuple[int, NDArray[np.uint8]] | None:
        """The oldest queued frame, waiting for one; None once the stream has ended."""
        with self.cond:
            while not self.queue and not self.finished:
                self.cond.wait(0.2)
            return self.queue.popleft() if self.queue else None

    def _push(self, number: int, frame: NDArray[np.uint8], t: float) -> None:
        with self.cond:
            if len(self.queue) >= self.source.options.queue_frames:
                self.queue.popleft()
                self.dropped += 1
            self.queue.append((number, frame))
            self.times[number] = t
            while len(self.times) > 256:
                self.times.popitem(last=False)
            self.cond.notify()

    def _read_connection(self, cap: cv2.VideoCapture, first_size: list) -> int:
        """Read frames until the connection ends; returns how many arrived."""
        got = 0
        while not self.stop.is_set():
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            t = time.time()
            got += 1
            self.received += 1
            size = (frame.shape[1], frame.shape[0])
            if not first_size:
                first_size.append(size)
                fps = cap.get(cv2.CAP_PROP_FPS)
                self.source.fps = float(fps) if fps and 0 < fps < 1000 else self.source.fps
            elif size != first_size[0]:
                self.error = FrameReadError(self.source.name, self.received, f"frame size {size[0]}x{size[1]} "
                                            f"differs from the first frame's {first_size[0][0]}x{first_size[0][1]}")
                break
            if (self.received - 1) % self.stride == 0:
                self._push(self.received, frame, t)
        return got

    def run(self) -> None:
        opts = self.source.options
        tries_left, delay, connections = opts.reconnect, opts.backoff_s, 0
        first_size: list[tuple[int, int]] = []
        try:
            while not self.stop.is_set():
                cap = self.source.open_capture()
                try:
                    got = self._read_connection(cap, first_size) if cap.isOpened() else 0
                finally:
                    cap.release()
                if got:
                    connections += 1
                    self.reconnects += connections > 1
                    tries_left, delay = opts.reconnect, opts.backoff_s
                if self.stop.is_set():
                    self.ended = "stopped"
                    break
                if self.error is not None:
                    self.ended = str(self.error)
                    break
                if tries_left <= 0:
                    self.ended = ("the stream ended" if got else "cannot open the stream") + (
                        f" after {opts.reconnect} reconnect attempt(s)" if opts.reconnect else "")
                    break
                tries_left -= 1
                self.stop.wait(delay)
                delay = min(2.0 * delay, opts.backoff_max_s)
        finally:
            with self.cond:
                self.finished = True
                self.cond.notify_all()


def open_stream(text: str, options: StreamOptions | None = None) -> StreamSource:
    """A live source for ``text`` (see :func:`is_live_input`); nothing is connected yet."""
    if not is_live_input(text):
        raise AmotError(f"{text}: not a stream URL ({', '.join(STREAM_SCHEMES)}), /dev/videoN or camera:N")
    if _SCHEME.match(text):
        try:
            parts = urlsplit(text)
            _ = parts.port  # parsing the port is what raises for "host:abc" or "host:70000"
        except ValueError as exc:
            raise AmotError(f"{text}: bad stream URL ({exc})") from None
        if not parts.hostname and not text.lower().startswith("udp://@"):
            raise AmotError(f"{text}: stream URL without a host")
    name = stream_name(text)
    return StreamSource(name=name, path=Path(name), kind="stream", fps=30.0, num_frames=None, size=None,
                        url=text, options=options or StreamOptions())


def split_inputs(inputs: list[str], options: StreamOptions | None = None
                 ) -> tuple[list[StreamSource], list[str], list[tuple[str, str]]]:
    """Live inputs as sources, the other inputs (paths, globs) as given, and bad stream URLs
    as ``(input, reason)``."""
    streams: list[StreamSource] = []
    rest: list[str] = []
    failures: list[tuple[str, str]] = []
    for text in inputs:
        if not is_live_input(text):
            rest.append(text)
            continue
        try:
            streams.append(open_stream(text, options))
        except AmotError as exc:
            failures.append((text, str(exc)))
    return streams, rest, failures


def unique_stream_names(streams: list[StreamSource], taken: set[str]) -> None:
    """Rename streams in place so no two sources share an output name (``name-2``, ...)."""
    for src in streams:
        name, n = src.name, 2
        while src.name in taken:
            src.name = f"{name}-{n}"
            n += 1
        src.path = Path(src.name)
        taken.add(src.name)
