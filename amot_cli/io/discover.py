"""Batch discovery: CLI inputs (video files, sequence folders, batch folders, glob patterns) ->
uniquely named :class:`~amot_cli.io.sources.FrameSource` sequences, plus one failure line per
input that could not be opened (a broken input never stops the others)."""
from __future__ import annotations

import glob
import os
import re
from collections import defaultdict
from pathlib import Path
from typing import Sequence

from amot_cli.errors import AmotError
from amot_cli.io.sources import (VIDEO_EXTS, FrameSource, is_mot_imdir, natural_key, open_source,
                                 sequence_kind)

KIND_ORDER = {"mot": 0, "visdrone": 1, "images": 2, "video": 3}  # who keeps a clashing name
_GLOB_CHARS = re.compile(r"[*?\[]")
_MAX_DEPTH = 3  # batch folders are searched this many levels down


def _expand_folder(folder: Path, depth: int, found: list[FrameSource],
                   failures: list[tuple[str, str]]) -> None:
    """Add the sequences in ``folder`` (itself one, or a batch folder searched ``depth`` deep)."""
    if sequence_kind(folder) is not None or is_mot_imdir(folder):
        _try_open(folder, found, failures)
        return
    if depth <= 0:
        return
    try:
        entries = sorted(os.scandir(folder), key=lambda e: natural_key(e.name))
    except OSError as exc:
        failures.append((str(folder), f"{folder}: cannot list ({exc.strerror})"))
        return
    for entry in entries:
        if entry.name.startswith("."):
            continue  # hidden, e.g. half-written ".<seq>.partial" folders
        child = Path(entry.path)
        if entry.is_dir():
            _expand_folder(child, depth - 1, found, failures)
        elif child.suffix.lower() in VIDEO_EXTS:
            _try_open(child, found, failures)


def _try_open(path: Path, found: list[FrameSource], failures: list[tuple[str, str]]) -> None:
    try:
        found.append(open_source(path))
    except AmotError as exc:
        failures.append((str(path), str(exc)))


def _parent_label(src: FrameSource) -> str:
    parent = src.path.resolve().parent
    if src.kind == "visdrone" and parent.name == "sequences":
        parent = parent.parent
    return parent.name or "root"


def _unique_names(sources: list[FrameSource]) -> None:
    """Make names unique in place: in a clash the sequence with ground truth (then mot, visdrone,
    images, video; then path order) keeps its name, the others get ``-<parent folder>`` (or
    ``-<kind>`` when in the same folder), else ``-<n>``."""
    groups: dict[str, list[FrameSource]] = defaultdict(list)
    for src in sources:
        groups[src.name].append(src)
    taken = set(groups)
    for name, group in groups.items():
        if len(group) < 2:
            continue
        group.sort(key=lambda s: (s.gt_path is None, KIND_ORDER.get(s.kind, 9), str(s.path)))
        for src in group[1:]:
            suffixes = [_parent_label(src), src.kind]
            if suffixes[0] == _parent_label(group[0]):
                suffixes.reverse()  # same folder (e.g. x.mp4 beside x/): the kind tells them apart
            for candidate in (f"{name}-{s}" for s in suffixes):
                if candidate not in taken:
                    break
            else:
                n = 2
                while f"{name}-{n}" in taken:
                    n += 1
                candidate = f"{name}-{n}"
            src.name = candidate
            taken.add(candidate)


def discover_sources(inputs: Sequence[str]) -> tuple[list[FrameSource], list[tuple[str, str]]]:
    """Expand inputs (video files, sequence folders, batch folders, glob patterns) into sources.

    Returns (sources sorted by name with unique names, failures as ``(input, one-line reason)``);
    a broken input does not stop the others. The same file or folder reached twice is kept once.
    """
    found: list[FrameSource] = []
    failures: list[tuple[str, str]] = []
    for text in inputs:
        n_found, n_fail = len(found), len(failures)
        if _GLOB_CHARS.search(text) and not Path(text).exists():
            matches = sorted(glob.glob(os.path.expanduser(text), recursive=True), key=natural_key)
            if not matches:
                failures.append((text, f"no files match {text}"))
                continue
            paths = [Path(m) for m in matches]
        else:
            paths = [Path(os.path.expanduser(text))]
        for p in paths:
            if not p.exists():
                failures.append((text, f"{p}: no such file or folder"))
            elif p.is_dir():
                _expand_folder(p, _MAX_DEPTH, found, failures)
            elif len(paths) == 1 or p.suffix.lower() in VIDEO_EXTS:  # a glob's other files: skipped
                _try_open(p, found, failures)
        if len(found) == n_found and len(failures) == n_fail:
            failures.append((text, f"no video or image frames found in {text}"))
    unique: dict[tuple[str, str], FrameSource] = {}
    for src in found:
        unique.setdefault((str(src.path.resolve()), src.kind), src)
    sources = list(unique.values())
    _unique_names(sources)
    sources.sort(key=lambda s: natural_key(s.name))
    return sources, failures
