"""Readers and writers for MOTChallenge and VisDrone-MOT text files.

Both formats are one detection per line, comma separated (whitespace is accepted too, as
MOTChallenge tools do)::

    MOTChallenge  frame,id,x,y,w,h,conf,class,visibility[,...]
    VisDrone-MOT  frame,id,x,y,w,h,score,category,truncation,occlusion

Boxes are ``x, y`` of the top-left corner and ``w, h``, in image pixels; frames and ids are
1-based. Rows keep the order of the file (evaluation tie-breaking depends on it, exactly as in
TrackEval). Readers parse boxes as float64 so that metrics match TrackEval bit for bit.

Malformed input raises :class:`~amot_cli.errors.InputFormatError` naming ``file:line``.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import InputFormatError

__all__ = ["MotTable", "read_mot", "write_mot", "read_visdrone", "write_visdrone",
           "atomic_write_text", "format_result_rows"]


@dataclass
class MotTable:
    """N detections as column arrays.

    Attributes:
        frames: (N,) int32, 1-based frame numbers.
        ids: (N,) int32 track / object ids.
        boxes_xywh: (N, 4) float, ``x, y`` top-left, ``w, h``, image pixels (readers: float64).
        scores: (N,) float32 confidence column (ground truth: 1 = evaluate, 0 = ignore).
        classes: (N,) int32 VisDrone category ids, or -1 when unknown.
        visibility: (N,) float32 ground-truth visibility, or -1.
    """

    frames: NDArray[np.int32]
    ids: NDArray[np.int32]
    boxes_xywh: NDArray[np.floating]
    scores: NDArray[np.float32]
    classes: NDArray[np.int32]
    visibility: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def select(self, mask: NDArray[np.bool_] | NDArray[np.integer]) -> MotTable:
        """Rows picked by a boolean mask (N,) or an index array, in the given order."""
        return MotTable(
            frames=self.frames[mask], ids=self.ids[mask], boxes_xywh=self.boxes_xywh[mask],
            scores=self.scores[mask], classes=self.classes[mask],
            visibility=self.visibility[mask],
        )

    @classmethod
    def empty(cls) -> MotTable:
        """A table with no rows."""
        return cls(
            frames=np.zeros(0, np.int32), ids=np.zeros(0, np.int32),
            boxes_xywh=np.zeros((0, 4), np.float64), scores=np.zeros(0, np.float32),
            classes=np.zeros(0, np.int32), visibility=np.zeros(0, np.float32),
        )

    @classmethod
    def concat(cls, tables: Iterable[MotTable]) -> MotTable:
        """Rows of all tables, one after the other."""
        tables = list(tables)
        if not tables:
            return cls.empty()
        return cls(
            frames=np.concatenate([t.frames for t in tables]),
            ids=np.concatenate([t.ids for t in tables]),
            boxes_xywh=np.concatenate([t.boxes_xywh for t in tables]).reshape(-1, 4),
            scores=np.concatenate([t.scores for t in tables]),
            classes=np.concatenate([t.classes for t in tables]),
            visibility=np.concatenate([t.visibility for t in tables]),
        )


# ----------------------------------------------------------------------------- parsing

def _split(line: str) -> list[str]:
    """Fields of one line: comma separated (one trailing comma tolerated) or whitespace."""
    if "," in line:
        if line.endswith(","):
            line = line[:-1]
        return [field.strip() for field in line.split(",")]
    return line.split()


def _parse_rows(path: str | os.PathLike[str], allowed_cols: Sequence[int],
                defaults: Sequence[float]) -> NDArray[np.float64]:
    """Parse a numeric text table into (N, len(defaults)) float64 (see :func:`parse_table`)."""
    return parse_table(path, allowed_cols, defaults)[0]


def parse_table(path: str | os.PathLike[str], allowed_cols: Sequence[int],
                defaults: Sequence[float]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Parse a numeric text table -> ((N, len(defaults)) float64 values, (N,) 1-based line
    numbers), padding short rows.

    ``allowed_cols`` are the accepted field counts; missing trailing columns take
    ``defaults``; extra columns beyond ``len(defaults)`` are dropped. Validates frame >= 1,
    integral frame and id, finite box values and w, h >= 0. The line numbers let callers
    that check more name the offending line too.
    """
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputFormatError(f"{name}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFormatError(f"{name}: cannot read ({exc})") from None
    width = len(defaults)
    lines = text.splitlines()
    line_no: list[int] = []
    rows: list[list[str]] = []
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            rows.append(_split(stripped))
            line_no.append(i + 1)
    if not rows:
        return np.zeros((0, width), np.float64), np.zeros(0, np.int64)

    counts = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = ~np.isin(counts, np.asarray(allowed_cols))
    if bad.any():
        k = int(np.argmax(bad))
        counts_text = [str(c) for c in allowed_cols]
        expected = (f"{counts_text[0]} to {counts_text[-1]}" if len(counts_text) > 2
                    else " or ".join(counts_text))
        raise InputFormatError(f"{name}:{line_no[k]}: expected {expected} columns, got {counts[k]}")

    if counts.min() == counts.max():
        uniform = rows
    else:  # mixed widths: cut every row to ``width`` fields, padding short ones with defaults
        default_fields = [repr(float(v)) for v in defaults]
        uniform = [(r + default_fields[len(r):])[:width] for r in rows]
    try:
        values = np.array(uniform, dtype=np.float64)
    except ValueError:
        for k, row in enumerate(rows):
            for field in row:
                try:
                    float(field)
                except ValueError:
                    raise InputFormatError(
                        f"{name}:{line_no[k]}: not a number: {field!r}") from None
        raise InputFormatError(f"{name}: cannot parse numbers") from None
    values = values[:, :width]
    if values.shape[1] < width:
        pad = np.broadcast_to(np.asarray(defaults[values.shape[1]:], np.float64),
                              (values.shape[0], width - values.shape[1]))
        values = np.concatenate([values, pad], axis=1)

    def fail(mask: NDArray[np.bool_], what: str) -> None:
        if mask.any():
            k = int(np.argmax(mask))
            raise InputFormatError(f"{name}:{line_no[k]}: {what}")

    fail(~np.isfinite(values[:, :6]).all(axis=1), "frame, id and box must be finite numbers")
    fail(values[:, 0] != np.floor(values[:, 0]), "frame must be an integer")
    fail(values[:, 0] < 1, "frame must be >= 1")
    fail(values[:, 1] != np.floor(values[:, 1]), "id must be an integer")
    fail((values[:, 4] < 0) | (values[:, 5] < 0), "negative box width or height")
    return values, np.asarray(line_no, np.int64)


def _table(values: NDArray[np.float64], vis_col: int | None) -> MotTable:
    """MotTable from parsed (N, >=8) values; ``vis_col`` None means no visibility column."""
    return MotTable(
        frames=values[:, 0].astype(np.int32),
        ids=values[:, 1].astype(np.int32),
        boxes_xywh=np.ascontiguousarray(values[:, 2:6], dtype=np.float64),
        scores=values[:, 6].astype(np.float32),
        classes=np.trunc(np.nan_to_num(values[:, 7], nan=-1.0)).astype(np.int32),
        visibility=(values[:, vis_col].astype(np.float32) if vis_col is not None
                    else np.full(values.shape[0], -1.0, np.float32)),
    )


def read_mot(path: str | os.PathLike[str]) -> MotTable:
    """Read a MOTChallenge file: ``frame,id,x,y,w,h[,conf[,class[,visibility[,...]]]]``.

    6 to 10 columns are accepted as the MOTChallenge tools do; missing columns default to
    conf 1, class -1, visibility -1 (MOT15-style ``-1,-1,-1`` tails are fine). An empty file
    is an empty table.
    """
    values = _parse_rows(path, allowed_cols=range(6, 11), defaults=(0, 0, 0, 0, 0, 0, 1, -1, -1))
    return _table(values, vis_col=8)


def read_visdrone(path: str | os.PathLike[str]) -> MotTable:
    """Read a VisDrone-MOT annotation or result file.

    ``frame,id,x,y,w,h,score,category,truncation,occlusion`` (10 columns; results may have 8).
    Truncation and occlusion are not kept (``visibility`` is -1).
    """
    values = _parse_rows(path, allowed_cols=(8, 10), defaults=(0, 0, 0, 0, 0, 0, 1, -1))
    return _table(values, vis_col=None)


# ----------------------------------------------------------------------------- writing

def _num(value: float, decimals: int) -> str:
    """Fixed-point with trailing zeros removed: 12.50 -> '12.5', 3.00 -> '3'."""
    text = f"{value:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to a temporary file next to ``path``, then rename it over ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _format_rows(table: MotTable, tail: str) -> str:
    """Lines ``frame,id,x,y,w,h,conf,class`` + ``tail`` sorted by frame then id.

    ``tail`` is "vis" for a visibility column or a literal such as ",-1,-1".
    """
    order = np.lexsort((table.ids, table.frames))
    lines = []
    for i in order.tolist():
        x, y, w, h = (float(v) for v in table.boxes_xywh[i])
        end = f",{float(table.visibility[i]):.4g}" if tail == "vis" else tail
        lines.append(
            f"{int(table.frames[i])},{int(table.ids[i])},{_num(x, 2)},{_num(y, 2)},"
            f"{_num(w, 2)},{_num(h, 2)},{float(table.scores[i]):.4g},{int(table.classes[i])}{end}"
        )
    return "\n".join(lines) + ("\n" if lines else "")


def format_result_rows(table: MotTable) -> str:
    """The text :func:`write_mot` (``kind="result"``) and :func:`write_visdrone` write for ``table``
    (the two result layouts are the same ten columns), so rows written frame by frame add up to
    the same file."""
    return _format_rows(table, ",-1,-1")


def write_mot(path: str | os.PathLike[str], table: MotTable, kind: str = "result") -> None:
    """Write a MOTChallenge file atomically, sorted by frame then id.

    ``kind="result"``: ``frame,id,x,y,w,h,conf,class,-1,-1``;
    ``kind="gt"``: ``frame,id,x,y,w,h,conf,class,visibility``. Boxes with 2 decimals.
    """
    if kind not in ("result", "gt"):
        raise ValueError(f"kind must be 'result' or 'gt', not {kind!r}")
    atomic_write_text(path, _format_rows(table, "vis" if kind == "gt" else ",-1,-1"))


def write_visdrone(path: str | os.PathLike[str], table: MotTable) -> None:
    """Write a VisDrone-MOT result file atomically: ``frame,id,x,y,w,h,score,category,-1,-1``."""
    atomic_write_text(path, _format_rows(table, ",-1,-1"))
