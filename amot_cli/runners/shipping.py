"""What crosses the network for a Ray batch: the model once, sources only where a worker lacks them.

* The model: its bytes go into the object store once (:class:`ModelBlob`); each worker
  process writes them to a file named by their SHA-256 in a node-local cache folder the first
  time, so workers need no copy of the package's model data.
* A source is read by the worker from its own path when that path shows the worker the same
  files the driver saw (:func:`fingerprint` — each file's path and size, plus a hash of the
  first and the last 64 KiB of the first and the last file). Otherwise the driver packs the
  files (:func:`pack_source`, at most :data:`SHIP_LIMIT_BYTES`, ``AMOT_RAY_SHIP_LIMIT_MB``
  overrides it) and the worker unpacks them into a temporary folder (:func:`unpack_source`).
* Results come back as the bytes of ``<seq>.txt`` and ``<seq>.mp4``; the driver writes them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from amot_cli.errors import AmotError
from amot_cli.io.sources import FrameSource

SHIP_LIMIT_BYTES = 1 << 30  # 1 GiB: a source larger than this must be on storage the workers see
_HEAD_BYTES = 64 << 10


def ship_limit_bytes() -> int:
    """:data:`SHIP_LIMIT_BYTES`, or ``AMOT_RAY_SHIP_LIMIT_MB`` megabytes (10^6 bytes) if set."""
    text = os.environ.get("AMOT_RAY_SHIP_LIMIT_MB")
    if not text:
        return SHIP_LIMIT_BYTES
    try:
        return int(float(text) * 1e6)
    except ValueError:
        raise AmotError(f"AMOT_RAY_SHIP_LIMIT_MB={text!r} is not a number of megabytes") from None


@dataclass(frozen=True)
class ModelBlob:
    """An ONNX model file's bytes and their SHA-256 (hex); ``name`` is the original file name."""

    name: str
    sha256: str
    data: bytes

    @classmethod
    def read(cls, path: Path) -> ModelBlob:
        data = path.read_bytes()
        return cls(path.name, hashlib.sha256(data).hexdigest(), data)

    def materialize(self, cache_dir: Path | None = None) -> Path:
        """The model as a file in ``cache_dir`` (default ``$TMPDIR/amot-ray-models``), written once
        (atomically) per node and reused; a cached file of the wrong size is rewritten."""
        folder = cache_dir or Path(tempfile.gettempdir()) / "amot-ray-models"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.sha256[:32]}-{self.name}"
        if not path.is_file() or path.stat().st_size != len(self.data):
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".model-", suffix=".partial")
            with os.fdopen(fd, "wb") as fh:
                fh.write(self.data)
            os.replace(tmp, path)
        return path


def source_files(source: FrameSource) -> list[Path]:
    """The files a worker reads to track ``source``: the video, or the frame images in order."""
    return [source.path] if source.kind == "video" else list(source.images)


def _edge_hash(path: Path, size: int) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as fh:
        h.update(fh.read(_HEAD_BYTES))
        if size > _HEAD_BYTES:
            fh.seek(max(_HEAD_BYTES, size - _HEAD_BYTES))
            h.update(fh.read(_HEAD_BYTES))
    return h.hexdigest()


def fingerprint(source: FrameSource) -> tuple:
    """``((path, size), ...)`` of :func:`source_files` plus the edge hashes of the first and
    last file: what a worker compares to decide whether it sees the driver's files.
    Raises OSError if a file cannot be read."""
    files = source_files(source)
    sizes = tuple((str(p), p.stat().st_size) for p in files)
    ends = {0, len(files) - 1} if files else set()
    return sizes, tuple(_edge_hash(files[i], sizes[i][1]) for i in sorted(ends))


def visible_here(source: FrameSource, expected: tuple) -> bool:
    """True if this machine shows the same files at the source's paths."""
    try:
        return fingerprint(source) == expected
    except OSError:
        return False


def pack_source(source: FrameSource, limit_bytes: int) -> list[bytes]:
    """The bytes of :func:`source_files`, in order; AmotError if they exceed ``limit_bytes``."""
    files = source_files(source)
    total = sum(p.stat().st_size for p in files)
    if total > limit_bytes:
        raise AmotError(f"{source.location}: not visible to the Ray worker and {total / 1e6:.0f} MB is more "
                        f"than the {limit_bytes / 1e6:.0f} MB amot ships (AMOT_RAY_SHIP_LIMIT_MB); put it "
                        "on storage every node sees at the same path")
    return [p.read_bytes() for p in files]


def unpack_source(source: FrameSource, blobs: list[bytes], folder: Path) -> FrameSource:
    """Write ``blobs`` (from :func:`pack_source`) into ``folder``; a copy of ``source`` reading
    them (same name, kind, frame count; its ``path`` points into ``folder``)."""
    files = source_files(source)
    if len(files) != len(blobs):
        raise AmotError(f"{source.name}: shipped {len(blobs)} file(s) for {len(files)}")
    folder.mkdir(parents=True, exist_ok=True)
    local = []
    for k, (orig, data) in enumerate(zip(files, blobs)):
        path = folder / f"{k:06d}-{orig.name}"
        path.write_bytes(data)
        local.append(path)
    if source.kind == "video":
        return dataclasses.replace(source, path=local[0])
    return dataclasses.replace(source, path=folder, images=tuple(local))
