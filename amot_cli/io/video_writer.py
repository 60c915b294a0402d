"""H.264 (yuv420p, +faststart) mp4 writing through the ffmpeg bundled by imageio-ffmpeg.

OpenCV's pip wheel cannot encode H.264, and its ``mp4v`` files do not play in browsers, so we
pipe raw BGR frames into imageio-ffmpeg's ffmpeg (``libx264``). The file is written under a
temporary name in the target folder and renamed on :meth:`H264Writer.close`; :meth:`abort`
(or an exception inside ``with``) removes it, so a half-written video never appears.
"""
from __future__ import annotations

import logging
import os
import weakref
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError

#: libx264 presets offered by ``amot track --x264-preset`` (fastest first)
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium")


class _NoFramesFilter(logging.Filter):
    """Drops imageio-ffmpeg's "No frames have been written; the written video is invalid."

    The generator logs it whenever it is closed before its first frame: by :meth:`H264Writer.abort`,
    but also when it is garbage-collected after a stop signal came at the wrong moment, outside
    any code of ours. A writer never keeps such a file (``abort`` deletes it), so the warning
    only adds noise to a clean stop's one-line message. A filter on the logger catches every
    path; raising the logger's level around ``abort`` caught only that one."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("No frames have been written")


_NO_FRAMES_FILTER = _NoFramesFilter()


def _discard(gen, tmp: Path) -> None:
    """Stop the encoder generator ``gen`` and delete its partial file ``tmp``."""
    try:
        gen.close()
    except Exception:  # noqa: BLE001 - the partial file is removed either way
        pass
    tmp.unlink(missing_ok=True)


class H264Writer:
    """Write (H, W, 3) BGR uint8 frames of one size to ``path`` at ``fps``."""

    def __init__(self, path: str | os.PathLike[str], fps: float, crf: int = 23, preset: str = "veryfast",
                 threads: int = 1) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.fps, self.crf, self.preset, self.threads = float(fps), crf, preset, threads
        self._gen = None
        self._cleanup: weakref.finalize | None = None   # abort(), or the garbage collector
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def open(self, width: int, height: int) -> None:
        """Start ffmpeg for frames of ``width`` x ``height`` (``write`` does it on the first frame).

        Starting ffmpeg forks; call this from the thread that runs NumPy/BLAS work, not
        concurrently with it (OpenBLAS' fork handler can deadlock a running BLAS call).
        """
        try:
            import imageio_ffmpeg
        except ImportError:  # pragma: no cover - a declared dependency
            raise AmotError("video output needs imageio-ffmpeg: pip install imageio-ffmpeg") from None
        logging.getLogger("imageio_ffmpeg").addFilter(_NO_FRAMES_FILTER)   # once: filters are a set
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._size = (width, height)
        self._gen = imageio_ffmpeg.write_frames(
            str(self.tmp), (width, height), fps=self.fps, codec="libx264", pix_fmt_in="bgr24",
            pix_fmt_out="yuv420p", macro_block_size=2, quality=None, bitrate=None,
            output_params=["-crf", str(self.crf), "-preset", self.preset, "-movflags", "+faststart",
                           "-threads", str(self.threads)],
            ffmpeg_log_level="error")
        # a writer dropped without close() or abort() (a stop at a bad moment) still removes its
        # partial file, when it is collected or at exit
        self._cleanup = weakref.finalize(self, _discard, self._gen, self.tmp)
        self._gen.send(None)

    def write(self, frame_bgr: NDArray[np.uint8]) -> None:
        h, w = frame_bgr.shape[:2]
        if self._gen is None:
            self.open(w, h)
        elif (w, h) != self._size:
            raise AmotError(f"{self.path.name}: frame size changed from {self._size} to {(w, h)}")
        self._gen.send(np.ascontiguousarray(frame_bgr))
        self.frames += 1

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._gen is None:
            return
        gen, self._gen = self._gen, None
        if self._cleanup is not None:
            self._cleanup.detach()
        gen.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        """Stop writing and delete the partial file (quietly: see :class:`_NoFramesFilter`)."""
        self._gen = None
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
