"""Frame sources (the "decode" stage): videos, image folders, MOTChallenge and VisDrone sequences.

:func:`open_source` opens one sequence (:func:`amot_cli.io.discover.discover_sources` expands
CLI inputs -- files, folders, batch folders, globs -- into uniquely named sequences).
:meth:`FrameSource.frames` yields ``(frame_number, BGR uint8 (H, W, 3))`` with 1-based frame
numbers in the original numbering (the n-th video frame / the n-th image in natural name order).
A video ``clip.mp4`` with a ``clip.gt.txt`` beside it (MOTChallenge rows) has that ground truth.

Damaged inputs (behaviour determined with OpenCV 4.x/5.x + its bundled FFmpeg):

* A truncated mp4 (``+faststart``, moov atom intact) opens and reports the full
  ``CAP_PROP_FRAME_COUNT``, decodes the frames whose data is present, then ``read()`` fails.
  We yield those frames, then raise :class:`FrameReadError` naming the first missing frame when
  the video ended more than :data:`FRAME_COUNT_TOLERANCE` frames before its declared count.
  A file that opens but yields no first frame is "not a readable video" at :func:`open_source`.
* A truncated JPEG is *not* an error for ``cv2.imread``: libjpeg prints "Premature end of JPEG
  file" and returns a grey-filled image. We therefore check that an end-of-image marker follows
  the last start-of-scan marker and raise :class:`FrameReadError` otherwise. Truncated PNGs make
  ``imdecode`` return ``None``, which is also a :class:`FrameReadError`.

FFmpeg's and OpenCV's own log lines (``[ WARN:0@...] global cap.cpp ...`` for a file no backend
can open) are silenced -- ``OPENCV_FFMPEG_LOGLEVEL=-8`` and OpenCV's log level FATAL unless the
user set ``OPENCV_LOG_LEVEL`` -- because the errors are reported through exceptions instead, as
one line.
"""
from __future__ import annotations

import configparser
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError

os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import cv2  # noqa: E402  (after the log level, which FFmpeg reads when it is first used)

if "OPENCV_LOG_LEVEL" not in os.environ:  # cv2 may already be imported: set it at run time
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_FATAL)

IMAGE_EXTS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"})
VIDEO_EXTS = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".ts",
                        ".mts", ".m2ts", ".wmv", ".flv", ".3gp", ".ogv", ".h264", ".264", ".hevc"})
FRAME_COUNT_TOLERANCE = 2  # a video may end this many frames short of CAP_PROP_FRAME_COUNT
#: videos up to this many pixels a frame are decoded on one FFmpeg thread: the reader runs
#: ahead of the network (which is the bottleneck), so frame threading only adds CPU time that
#: the network's threads need. Measured on 1280x720 H.264 (2 cores): decoding alone, about
#: 1 ms less CPU a frame; inside ``amot track`` with the COCO default, 13-16 ms less process
#: CPU a frame and +2 FPS (``benchmarks/speed.py --decode-threads 0 1``). Larger frames keep
#: FFmpeg's own choice so that decoding keeps up (a guess, not measured here).
ONE_THREAD_DECODE_PIXELS = 1920 * 1088


class FrameReadError(AmotError):
    """A source broke mid-way: ``.frame`` is the 1-based index of the first frame that could not
    be read, ``.source`` the source's name."""

    def __init__(self, source: str, frame: int, reason: str) -> None:
        super().__init__(f"{source}: frame {frame}: {reason}")
        self.source = source
        self.frame = frame
        self.reason = reason

    def __reduce__(self) -> tuple[type, tuple[str, int, str]]:  # picklable across processes
        return (type(self), (self.source, self.frame, self.reason))


def natural_key(name: str) -> list[object]:
    """Sort key that orders 'f2' before 'f10' (digit runs compare as numbers)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside ``folder`` (not hidden), in natural name order."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    files = [Path(e.path) for e in entries if not e.name.startswith(".")
             and os.path.splitext(e.name)[1].lower() in IMAGE_EXTS and e.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))


def _jpeg_truncated(data: NDArray[np.uint8]) -> bool:
    """True if a JPEG byte buffer lacks an end-of-image marker after its last scan."""
    tail = bytes(data[-64:]).rstrip(b"\x00\r\n\t ")
    if tail.endswith(b"\xff\xd9"):
        return False  # the common case: EOI at the end
    raw = data.tobytes()
    return raw.rfind(b"\xff\xd9") < raw.rfind(b"\xff\xda")


def read_image(path: Path) -> NDArray[np.uint8] | None:
    """Decode an image file to BGR uint8 (H, W, 3) (unicode paths work); None if unreadable,
    truncated or empty."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError:
        return None
    if data.size < 8:
        return None
    if data[0] == 0xFF and data[1] == 0xD8 and _jpeg_truncated(data):
        return None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if image is None or image.ndim != 3 or image.shape[2] != 3:
        return None
    return image


@dataclass
class FrameSource:
    """One sequence to track.

    ``name`` is used for output files (``<name>.txt``); ``fps`` in frames per second;
    ``size`` is (width, height) in pixels when known without decoding everything; ``images``
    holds the frame files of image sources (natural order) and is empty for videos.
    """

    name: str
    path: Path
    kind: str  # "video" | "images" | "mot" | "visdrone"
    fps: float
    num_frames: int | None
    size: tuple[int, int] | None
    gt_path: Path | None = None
    gt_format: str | None = None  # "mot" | "visdrone" | None
    images: tuple[Path, ...] = ()
    #: FFmpeg decoder threads of a video (0: FFmpeg's choice); None: 1 up to
    #: ``ONE_THREAD_DECODE_PIXELS`` a frame, else 0. Decoded frames are the same either way.
    decode_threads: int | None = None

    live: ClassVar[bool] = False    # a live stream (amot_cli.io.streams): no end to wait for
    read_ahead: ClassVar[int] = 6   # frames the pipeline may decode ahead of the tracker

    @property
    def location(self) -> str:
        """Where the frames come from, as the user named it (a path, or a stream URL)."""
        return str(self.path)

    def stats(self) -> dict:
        """Source counters for summary.json (a stream's dropped frames, reconnects); {} here."""
        return {}

    def frame_time(self, frame_no: int) -> float | None:
        """Unix time at which a live source captured ``frame_no``; None for files."""
        return None

    def frames(self, max_frames: int | None = None, stride: int = 1
               ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """Yield ``(frame_number, BGR uint8 (H, W, 3))``: frames 1, 1+stride, 1+2·stride, …
        (numbers in the original numbering), at most ``max_frames`` of them.

        Raises :class:`FrameReadError` at the first frame that cannot be read (unreadable or
        truncated image, missing image file, a video ending more than
        :data:`FRAME_COUNT_TOLERANCE` frames before its declared count, a frame whose size
        differs from the first); frames before it are yielded first. Closing the generator
        releases the video capture.
        """
        if stride < 1:
            raise AmotError(f"stride must be >= 1, not {stride}")
        if max_frames is not None and max_frames <= 0:
            return
        if self.kind == "video":
            yield from self._video_frames(max_frames, stride)
        else:
            yield from self._image_frames(max_frames, stride)

    def _check_size(self, frame_no: int, frame: NDArray[np.uint8], first: tuple[int, int] | None
                    ) -> tuple[int, int]:
        size = (frame.shape[1], frame.shape[0])
        if first is not None and size != first:
            raise FrameReadError(self.name, frame_no, f"frame size {size[0]}x{size[1]} differs from "
                                 f"the first frame's {first[0]}x{first[1]}")
        return size

    def _image_frames(self, max_frames: int | None, stride: int
                      ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        total = len(self.images) if self.num_frames is None else max(self.num_frames, 0)
        first: tuple[int, int] | None = None
        yielded = 0
        for frame_no in range(1, total + 1, stride):
            if max_frames is not None and yielded >= max_frames:
                return
            if frame_no > len(self.images):
                raise FrameReadError(self.name, frame_no, f"image file missing ({len(self.images)} "
                                     f"images for {total} frames)")
            path = self.images[frame_no - 1]
            image = read_image(path)
            if image is None:
                raise FrameReadError(self.name, frame_no, f"{path}: unreadable or truncated image")
            first = self._check_size(frame_no, image, first)
            yield frame_no, image
            yielded += 1

    def video_decode_threads(self) -> int:
        """FFmpeg decoder threads this video is opened with (0: FFmpeg's choice)."""
        if self.decode_threads is not None:
            return max(0, int(self.decode_threads))
        w, h = self.size or (0, 0)
        return 1 if 0 < w * h <= ONE_THREAD_DECODE_PIXELS else 0

    def _video_frames(self, max_frames: int | None, stride: int
                      ) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        threads = self.video_decode_threads()
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG,
                               [cv2.CAP_PROP_N_THREADS, threads] if threads else [])
        try:
            if not cap.isOpened():
                raise FrameReadError(self.name, 1, f"{self.path}: cannot open the video")
            first: tuple[int, int] | None = None
            frame_no, wanted, yielded = 0, 1, 0
            while max_frames is None or yielded < max_frames:
                frame_no += 1
                if frame_no == wanted:
                    ok, frame = cap.read()
                else:
                    ok, frame = cap.grab(), None  # skipped by the stride: demux+decode, no convert
                if not ok:
                    declared = self.num_frames or 0
                    if frame_no - 1 < declared - FRAME_COUNT_TOLERANCE:
                        raise FrameReadError(self.name, frame_no, f"video ended or is damaged after "
                                             f"{frame_no - 1} of {declared} frames")
                    return
                if frame is not None:
                    first = self._check_size(frame_no, frame, first)
                    yield frame_no, frame
                    yielded += 1
                    wanted += stride
        finally:
            cap.release()


def _looks_like_text(head: bytes) -> bool:
    """Empty, or NUL-free valid UTF-8 (a renamed text file, never a container)."""
    try:
        return not head or (b"\x00" not in head and bool(head.decode("utf-8")))
    except UnicodeDecodeError:
        return False


def open_video(path: Path) -> FrameSource:
    """A video file as a source; AmotError 'X: not a readable video' if no frame decodes."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        raise AmotError(f"{path}: cannot read ({exc.strerror})") from None
    if _looks_like_text(head):
        raise AmotError(f"{path}: not a readable video ({'empty file' if not head else 'a text file'})")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise AmotError(f"{path}: not a readable video")
        ok, frame = cap.read()
        if not ok or frame is None:
            raise AmotError(f"{path}: not a readable video (no frame could be decoded)")
        fps = cap.get(cv2.CAP_PROP_FPS)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    gt = path.with_name(f"{path.stem}.gt.txt")  # ground truth beside a clip (as in samples/)
    return FrameSource(name=path.stem, path=path, kind="video",
                       fps=float(fps) if fps and 0 < fps < 1000 else 30.0,
                       num_frames=count if count > 0 else None,
                       size=(frame.shape[1], frame.shape[0]),
                       gt_path=gt if gt.is_file() else None, gt_format="mot" if gt.is_file() else None)


def _read_seqinfo(ini: Path) -> dict[str, str]:
    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(ini.read_text(encoding="utf-8", errors="replace"))
    except (configparser.Error, OSError) as exc:
        raise AmotError(f"{ini}: unreadable seqinfo.ini ({str(exc).splitlines()[0]})") from None
    section = parser["Sequence"] if parser.has_section("Sequence") else {}
    return {k.lower(): v.strip() for k, v in section.items()}


def _number(text: str | None, default: float | None = None) -> float | None:
    try:
        return float(text) if text else default
    except ValueError:
        return default


def _first_size(images: Sequence[Path]) -> tuple[int, int] | None:
    image = read_image(images[0]) if images else None
    return None if image is None else (image.shape[1], image.shape[0])


def open_mot(folder: Path) -> FrameSource:
    """A MOTChallenge sequence (``seqinfo.ini``; images in its ``imDir``, gt in ``gt/gt.txt``).
    The name is the folder name, as ``amot eval`` names the sequence."""
    info = _read_seqinfo(folder / "seqinfo.ini")
    im_dir = folder / info.get("imdir", "img1")
    images = list_images(im_dir)
    ext = info.get("imext", "").lower()
    if ext:
        images = [p for p in images if p.suffix.lower() == ext] or images
    if not images:
        raise AmotError(f"{folder}: no image frames found in {im_dir}")
    length = int(_number(info.get("seqlength"), 0) or 0)
    num = length if length > 0 else len(images)
    fps = _number(info.get("framerate"), 30.0) or 30.0
    w, h = (int(_number(info.get(k), 0) or 0) for k in ("imwidth", "imheight"))
    gt = folder / "gt" / "gt.txt"
    return FrameSource(name=folder.name, path=folder, kind="mot", fps=fps if fps > 0 else 30.0,
                       num_frames=num, size=(w, h) if w and h else _first_size(images),
                       gt_path=gt if gt.is_file() else None, gt_format="mot" if gt.is_file() else None,
                       images=tuple(images[:num]))


def open_image_folder(folder: Path, kind: str = "images") -> FrameSource:
    """A folder of frames; ``kind="visdrone"`` for ``<root>/sequences/<seq>`` (gt in
    ``<root>/annotations/<seq>.txt``)."""
    images = list_images(folder)
    if not images:
        raise AmotError(f"no video or image frames found in {folder}")
    gt: Path | None = None
    if kind == "visdrone":
        candidate = folder.parent.parent / "annotations" / f"{folder.name}.txt"
        gt = candidate if candidate.is_file() else None
    name = folder.name
    if name == "img1" and kind == "images":  # a bare MOT-style image dir: name it after the sequence
        name = folder.resolve().parent.name
    return FrameSource(name=name, path=folder, kind=kind, fps=30.0, num_frames=len(images),
                       size=_first_size(images), gt_path=gt, gt_format="visdrone" if gt else None,
                       images=tuple(images))


def sequence_kind(folder: Path) -> str | None:
    """'mot' / 'visdrone' / 'images' if ``folder`` itself is one sequence, else None."""
    if (folder / "seqinfo.ini").is_file():
        return "mot"
    if not list_images(folder):
        return None
    return "visdrone" if folder.parent.name == "sequences" else "images"


def is_mot_imdir(folder: Path) -> bool:
    """True if ``folder`` is the image folder (``imDir``) of a MOTChallenge sequence."""
    ini = folder.parent / "seqinfo.ini"
    return bool(folder.name) and ini.is_file() and _read_seqinfo(ini).get("imdir", "img1") == folder.name


def open_source(path: str | Path) -> FrameSource:
    """Open one sequence: a video file, an image folder, a MOTChallenge or VisDrone sequence.

    Raises AmotError with a one-line message for a missing path, a folder without frames, or a
    file that is not a readable video.
    """
    p = Path(path)
    if not p.exists():
        raise AmotError(f"{p}: no such file or folder")
    if p.is_dir():
        if is_mot_imdir(p):
            return open_mot(p.parent)  # the imDir of a MOT sequence: the sequence itself
        kind = sequence_kind(p)
        if kind == "mot":
            return open_mot(p)
        if kind is None:
            raise AmotError(f"no video or image frames found in {p}")
        return open_image_folder(p, kind)
    if p.suffix.lower() in IMAGE_EXTS:
        raise AmotError(f"{p}: a single image, not a sequence (pass the folder of frames)")
    return open_video(p)
