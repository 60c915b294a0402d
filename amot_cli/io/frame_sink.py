"""Outputs that follow the tracker frame by frame, for programs that read them while it runs.

* A live source's ``<name>.txt``: result rows appended and flushed after every frame (a stream
  has no end to wait for). The text is :func:`~amot_cli.io.mot_text.format_result_rows`' own,
  so when the stream ends, the atomic rewrite of the whole table gives the same bytes.
* ``--jsonl PATH`` (``-``: standard output): one JSON object per tracked frame::

    {"sequence": "cam1", "frame": 57, "time": 1765700000.123,
     "tracks": [{"id": 3, "class": 4, "class_name": "car", "box": [x, y, w, h], "score": 0.91}]}

  ``time`` is the Unix time the frame was captured (live sources) or tracked (files); boxes
  are top-left x, y and width, height in image pixels (2 decimals), classes VisDrone ids.
  Live sources add ``latency_ms`` (capture to output) and ``dropped`` (frames dropped so far
  because the tracker fell behind). Each object is one ``write`` of one line, flushed.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np

from amot_cli.detect.model_meta import VISDRONE_NAME
from amot_cli.errors import AmotError
from amot_cli.io.mot_text import MotTable, format_result_rows

if TYPE_CHECKING:
    from amot_cli.io.sources import FrameSource
    from amot_cli.pipeline import TrackOptions
    from amot_cli.tracking.tracker import TrackedObjects


def open_jsonl(target: str, truncate: bool) -> IO[str]:
    """Standard output for ``-``, else ``target`` opened for appending (emptied first if
    ``truncate``); line buffered."""
    if target == "-":
        return sys.stdout
    path = Path(target)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "w" if truncate else "a", encoding="utf-8", buffering=1)
    except OSError as exc:
        raise AmotError(f"cannot write --jsonl {target}: {exc.strerror or exc}") from None


class FrameSink:
    """Per-frame writers of one sequence; :meth:`open` returns None when nothing follows it."""

    def __init__(self, source: FrameSource, rows_path: Path | None, jsonl: str | None) -> None:
        self.source = source
        self.rows = open(rows_path, "w", encoding="utf-8", newline="\n") if rows_path else None
        self.jsonl = open_jsonl(jsonl, truncate=False) if jsonl else None

    @classmethod
    def open(cls, source: FrameSource, out_dir: Path, opts: TrackOptions) -> FrameSink | None:
        rows = out_dir / f"{source.name}.txt" if source.live else None
        if rows is None and not opts.jsonl:
            return None
        return cls(source, rows, opts.jsonl)

    def frame(self, number: int, tracked: TrackedObjects) -> None:
        """Write frame ``number``'s tracks (boxes_xyxy (M, 4) image px, ids, classes, scores)."""
        xyxy = tracked.boxes_xyxy.astype(np.float64)
        xywh = np.c_[xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]]
        if self.rows is not None:
            m = len(tracked)
            table = MotTable(np.full(m, number, np.int32), tracked.ids.astype(np.int32), xywh,
                             tracked.scores.astype(np.float32), tracked.classes.astype(np.int32),
                             np.full(m, -1, np.float32))
            self.rows.write(format_result_rows(table))
            self.rows.flush()
        if self.jsonl is not None:
            now = time.time()
            captured = self.source.frame_time(number)
            obj: dict = {"sequence": self.source.name, "frame": int(number),
                         "time": round(captured if captured is not None else now, 3),
                         "tracks": [{"id": int(i), "class": int(c), "class_name": VISDRONE_NAME.get(int(c), str(c)),
                                     "box": [round(float(v), 2) for v in box], "score": round(float(s), 4)}
                                    for i, c, box, s in zip(tracked.ids, tracked.classes, xywh, tracked.scores)]}
            if captured is not None:
                obj["latency_ms"] = round(1000.0 * (now - captured), 1)
                obj.update(self.source.stats())
            self.jsonl.write(json.dumps(obj, separators=(",", ":")) + "\n")
            self.jsonl.flush()

    def close(self) -> None:
        if self.rows is not None:
            self.rows.close()
        if self.jsonl is not None and self.jsonl is not sys.stdout:
            self.jsonl.close()
