"""H.264 (yuv420p, +faststart) mp4 writing through the ffmpeg executable bundled by imageio-ffmpeg.

OpenCV's pip wheel cannot encode H.264, and its ``mp4v`` files do not play in browsers, so we
pipe raw BGR frames into imageio-ffmpeg's ffmpeg (``libx264``). The file is written under a
temporary name in the target folder and renamed on :meth:`H264Writer.close`; :meth:`abort`
(or an exception inside ``with``) removes it, so a half-written video never appears.

Why the process is started here and not by ``imageio_ffmpeg.write_frames``: that generator
starts ffmpeg with ``preexec_fn=os.setpgrp`` (to keep a terminal's Ctrl-C away from the
encoder). A ``preexec_fn`` runs Python in the forked child before ``exec``, which can deadlock
in a process whose other threads hold locks at the fork (imageio-ffmpeg issue #58; the Python
docs warn of it too): the child never becomes ffmpeg, the first frame fills the pipe and the
tracker hangs, stop signal included (the likely cause of a stream test that hung once in CI
while onnxruntime ran in the network thread; not reproduced here). Here
``start_new_session=True`` does the same job (a new session is a new process group) inside
CPython's fork-exec code, with no Python in the child, so ``subprocess`` may use ``vfork``; on
Windows ``CREATE_NEW_PROCESS_GROUP`` keeps the console's Ctrl-C away instead. Only the
executable comes from imageio-ffmpeg.
"""
from __future__ import annotations

import os
import subprocess
import tempfile
import time
import weakref
from fractions import Fraction
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError

#: libx264 presets offered by ``amot track --x264-preset`` (fastest first)
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium")

#: seconds :meth:`H264Writer.close` waits for a finishing ffmpeg that no longer writes its file
#: (the +faststart pass rewrites a long video once, so the wait itself is not bounded)
CLOSE_STALL_S = 60.0


def _discard(proc: subprocess.Popen, log: IO[bytes], tmp: Path) -> None:
    """Kill the encoder ``proc`` and delete its partial file ``tmp`` (abort, or the collector)."""
    try:
        proc.kill()
        proc.wait(timeout=10)
    except (OSError, subprocess.TimeoutExpired):  # already gone, or a zombie we cannot reap
        pass
    for f in (proc.stdin, log):
        try:
            if f is not None:
                f.close()
        except OSError:   # a broken pipe's buffered bytes cannot be flushed: nothing to keep
            pass
    tmp.unlink(missing_ok=True)


def _first_error(log: IO[bytes]) -> str:
    """The first line ffmpeg wrote to its log (``-v error``: errors only; the first names the
    cause, the rest are its consequences), or a placeholder."""
    try:
        log.seek(0)
        lines = [ln.strip() for ln in log.read(8000).decode("utf-8", "replace").splitlines()]
    except (OSError, ValueError):
        lines = []
    lines = [ln for ln in lines if ln]
    return lines[0] if lines else "no message from ffmpeg"


class H264Writer:
    """Write (H, W, 3) BGR uint8 frames of one size to ``path`` at ``fps``."""

    def __init__(self, path: str | os.PathLike[str], fps: float, crf: int = 23, preset: str = "veryfast",
                 threads: int = 1) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.fps, self.crf, self.preset, self.threads = float(fps), crf, preset, threads
        self._proc: subprocess.Popen | None = None
        self._log: IO[bytes] | None = None
        self._cleanup: weakref.finalize | None = None   # abort(), or the garbage collector / exit
        self._size: tuple[int, int] | None = None
        self._aborted = False
        self.frames = 0

    def command(self, width: int, height: int) -> list[str]:
        """The ffmpeg command line for ``width`` x ``height`` frames (odd sizes are scaled to
        the next even one: yuv420p needs even sides)."""
        try:
            import imageio_ffmpeg
        except ImportError:  # pragma: no cover - a declared dependency
            raise AmotError("video output needs imageio-ffmpeg: pip install imageio-ffmpeg") from None
        fps = Fraction(self.fps).limit_denominator(100000)
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-nostats", "-v", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{width}x{height}", "-r", str(fps), "-i", "-",
               "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", str(self.crf), "-preset", self.preset,
               "-threads", str(self.threads), "-movflags", "+faststart"]
        if width % 2 or height % 2:
            cmd += ["-vf", f"scale={width + width % 2}:{height + height % 2}"]
        return cmd + ["-f", "mp4", str(self.tmp)]

    def open(self, width: int, height: int) -> None:
        """Start ffmpeg for frames of ``width`` x ``height`` (``write`` does it on the first frame)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        cmd = self.command(width, height)
        self._size = (width, height)
        self._log = tempfile.TemporaryFile()
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                          stderr=self._log, start_new_session=True,
                                          creationflags=getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0))
        except OSError as exc:
            self._log.close()
            raise AmotError(f"{self.path.name}: cannot start ffmpeg: {exc.strerror or exc}") from None
        # a writer dropped without close() or abort() (a stop at a bad moment) still removes its
        # partial file, when it is collected or at exit
        self._cleanup = weakref.finalize(self, _discard, self._proc, self._log, self.tmp)

    def write(self, frame_bgr: NDArray[np.uint8]) -> None:
        """Append one (H, W, 3) BGR uint8 frame (the size of the first)."""
        h, w = frame_bgr.shape[:2]
        if self._aborted:
            raise AmotError(f"{self.path.name}: the writer was aborted")
        if self._proc is None:
            self.open(w, h)
        elif (w, h) != self._size:
            raise AmotError(f"{self.path.name}: frame size changed from {self._size} to {(w, h)}")
        assert self._proc is not None and self._proc.stdin is not None
        try:
            self._proc.stdin.write(np.ascontiguousarray(frame_bgr, dtype=np.uint8).data)
        except OSError:   # ffmpeg exited (bad option, disk full): say what it said
            raise AmotError(f"{self.path.name}: ffmpeg stopped: {self._reason()}") from None
        self.frames += 1

    def _reason(self) -> str:
        if self._proc is not None:
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        return _first_error(self._log) if self._log is not None else "no message from ffmpeg"

    def close(self) -> None:
        """Finish the file (ffmpeg flushes its last frames) and move it into place. A writer
        that received no frame keeps no file (an mp4 without frames plays nowhere): error."""
        proc, log = self._proc, self._log
        if proc is None or log is None:
            return
        try:
            if self.frames == 0:
                raise AmotError(f"{self.path.name}: no frame was written")
            try:
                proc.stdin.close()   # type: ignore[union-attr]
            except OSError:
                pass   # ffmpeg is gone: its exit status below says why
            rc = self._wait_for_exit(proc)
            if rc != 0:
                raise AmotError(f"{self.path.name}: ffmpeg failed (exit {rc}): {_first_error(log)}")
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._proc = None
        if self._cleanup is not None:
            self._cleanup.detach()
        log.close()

    def _wait_for_exit(self, proc: subprocess.Popen) -> int:
        """ffmpeg's exit status once it has finished the file; an AmotError if it stops
        writing the file for :data:`CLOSE_STALL_S` without exiting."""
        seen, since = None, time.monotonic()
        while True:
            try:
                return proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                try:
                    st = self.tmp.stat()
                    now: tuple[int, int] | None = (st.st_size, st.st_mtime_ns)
                except OSError:
                    now = None
                if now != seen:
                    seen, since = now, time.monotonic()
                elif time.monotonic() - since > CLOSE_STALL_S:
                    raise AmotError(f"{self.path.name}: ffmpeg stopped writing for "
                                    f"{CLOSE_STALL_S:.0f} s without finishing") from None

    def abort(self) -> None:
        """Stop writing and delete the partial file (from any thread: a write blocked on the
        pipe then fails, and later writes are refused)."""
        self._aborted = True
        self._proc = None
        if self._cleanup is not None:
            self._cleanup()   # runs once: a second abort() or the collector finds it done
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> "H264Writer":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
