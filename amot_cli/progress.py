"""A one-line progress bar on stderr: frames, frames/s and ETA per sequence, batch position."""
from __future__ import annotations

import sys
import time


def format_eta(seconds: float) -> str:
    """``m:ss`` (minutes may exceed 59)."""
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


class ProgressLine:
    """Redraws ``[k/n] name |#####     | done/total  fps  ETA`` at most every ``interval_s``."""

    def __init__(self, enabled: bool, interval_s: float = 0.25, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval_s = interval_s
        self._last = 0.0
        self.prefix, self.total = "", None
        self.batch_done, self.batch_total = 0, 0

    def start(self, prefix: str, total: int | None, batch_done: int = 0, batch_total: int = 0) -> None:
        """A new sequence of ``total`` frames; ``batch_done``/``batch_total`` frames of the batch."""
        self.prefix, self.total, self._last = prefix, total, 0.0
        self.batch_done, self.batch_total = batch_done, batch_total

    def update(self, done: int, elapsed_s: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.interval_s and (self.total is None or done < self.total):
            return
        fps = done / elapsed_s if elapsed_s > 0 else 0.0
        if self.total:
            frac = min(1.0, done / self.total)
            bar = "#" * int(frac * 24) + " " * (24 - int(frac * 24))
            eta = (self.total - done) / fps if fps > 0 else 0.0
            text = f"{self.prefix} |{bar}| {done}/{self.total} {fps:5.1f} fps ETA {format_eta(eta)}"
        else:
            text = f"{self.prefix} {done} frames {fps:5.1f} fps"
        if self.batch_total:
            text += f" | batch {min(100, 100 * (self.batch_done + done) // self.batch_total)}%"
        self.show(text, force=True)

    def show(self, text: str, force: bool = False) -> None:
        """Redraw the line as ``text`` (at most every ``interval_s`` unless ``force``)."""
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < self.interval_s):
            return
        self._last = now
        self.stream.write("\r" + text[:160] + "\033[K")
        self.stream.flush()

    def end(self) -> None:
        if self.enabled:
            self.stream.write("\r\033[K")
            self.stream.flush()
