"""Training data sources behind one interface: pairs of labelled frames of one sequence.

Sources: the synthetic stream (:class:`SynthSource`, ``amot synth`` scenes rendered on the
fly) and annotated sequences on disk (:class:`DiskSource`) in the VisDrone2019-MOT, UAVDT-M
and MOTChallenge layouts (:func:`open_data_dir` finds which). Every source answers
``pair(rng, max_gap)`` with two frames of one sequence ``gap`` frames apart (1..max_gap),
their boxes, annotation ids, VisDrone category ids, visibility and ignored regions; the pair
sampler (:mod:`export.pairs`) does the rest for all of them alike.

Annotation rules (image pixels, boxes top-left x, y, width, height):

- VisDrone-MOT ``annotations/<seq>.txt``: ``frame,id,x,y,w,h,score,category,truncation,
  occlusion``. Categories 0 (ignored region) and 11 (others) and rows with score 0 become
  ignored regions. Visibility = occlusion {0: 1, 1: 0.75, 2: 0.35} x truncation {0: 1,
  1: 0.75}.
- UAVDT ``GT/<seq>_gt_whole.txt``: ``frame,id,x,y,w,h,out_of_view,occlusion,category`` with
  car 1, truck 2, bus 3 (VisDrone 4, 6, 9; UAVDT calls vans cars and has no pedestrians, so
  those classes get no heatmap loss from it); ``<seq>_gt_ignore.txt`` (optional) holds ignored
  regions. Visibility = occlusion {1: 1, 2: 0.85, 3: 0.5, 4: 0.15} x out-of-view {1: 1,
  2: 0.85, 3: 0.6}.
- MOTChallenge ``<seq>/gt/gt.txt``: ``frame,id,x,y,w,h,flag,class,visibility``; classes are
  VisDrone ids (what ``amot synth`` writes) or MOT17's (``mot_classes="mot17"``). Flag 0 rows and
  class 0 rows are ignored regions.

A malformed line raises :class:`~amot_cli.errors.InputFormatError` naming file and line; a
sequence without annotations, or annotations without images, is an error, never a skip.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError, InputFormatError
from amot_cli.io.mot_text import parse_table
from amot_cli.synth import SyntheticScene, get_preset

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp")
ALL_CATEGORIES = frozenset(range(1, 11))
UAVDT_TO_VISDRONE = {1: 4, 2: 6, 3: 9}
# MOT17 class -> VisDrone category; 0 = ignored region (distractors, occluders, reflections)
MOT17_TO_VISDRONE = {1: 1, 2: 1, 3: 4, 4: 3, 5: 10, 6: 0, 7: 1, 8: 0, 9: 0, 10: 0, 11: 0, 12: 0, 13: 0}


@dataclass
class LabelledFrame:
    """One frame and its labels. image_bgr (H, W, 3) uint8; boxes_xywh (N, 4) px; ids (N,)
    annotation ids, unique within ``sequence_key``; classes (N,) VisDrone ids; visibility (N,)
    in [0, 1]; ignore_xywh (K, 4) px; categories: the VisDrone ids this source annotates."""

    image_bgr: NDArray[np.uint8]
    boxes_xywh: NDArray[np.float64]
    ids: NDArray[np.int64]
    classes: NDArray[np.int64]
    visibility: NDArray[np.float32]
    ignore_xywh: NDArray[np.float64]
    sequence_key: str
    categories: frozenset[int] = ALL_CATEGORIES


class DataSource(Protocol):
    """What the pair sampler draws from."""

    name: str

    def pair(self, rng: np.random.Generator, max_gap: int) -> tuple[LabelledFrame, LabelledFrame]:
        """Two frames of one sequence, 1..max_gap frames apart (either order)."""
        ...


# ----------------------------------------------------------------------------- synthetic

class SynthSource:
    """Live ``amot synth`` scenes, each used for ``frames_per_scene`` frames, then replaced.

    presets: preset name -> share; overrides: SceneConfig fields for every scene (e.g.
    ``vehicle_shares``); jpeg_prob: chance a frame gets a JPEG round trip (quality 55-95).
    """

    def __init__(self, seed: int, presets: dict[str, float] | None = None, pool: int = 8,
                 frames_per_scene: int = 240, size: tuple[int, int] = (1280, 720),
                 overrides: dict[str, object] | None = None, jpeg_prob: float = 0.7) -> None:
        self.name = "synth"
        self.rng = np.random.default_rng(seed)
        self.presets = presets or {"uav": 0.6, "hard": 0.25, "easy": 0.15}
        self.frames_per_scene, self.size, self.jpeg_prob = frames_per_scene, size, jpeg_prob
        self.overrides = dict(overrides or {})
        self.uid = 0
        self.scenes = [self._new_scene() for _ in range(pool)]

    def _new_scene(self) -> list:
        names = list(self.presets)
        p = np.array([self.presets[n] for n in names], np.float64)
        cfg = get_preset(str(self.rng.choice(names, p=p / p.sum()))).with_overrides(**self.overrides)
        self.uid += 1
        return [SyntheticScene(cfg, int(self.rng.integers(2**31)), self.size), 0, f"synth:{self.uid}"]

    def _labelled(self, scene: SyntheticScene, key: str) -> LabelledFrame:
        f = scene.next_frame(render=True)
        image = f.image_bgr
        if self.rng.random() < self.jpeg_prob:  # what a JPEG-compressed video frame looks like
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(self.rng.integers(55, 96))])
            image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        # synthetic labels are complete, also inside the parking lots that evaluation ignores:
        # no ignored regions in training
        return LabelledFrame(image, f.boxes_xywh.astype(np.float64), f.ids.astype(np.int64),
                             f.classes.astype(np.int64), f.visibility, np.zeros((0, 4), np.float64), key)

    def pair(self, rng: np.random.Generator, max_gap: int) -> tuple[LabelledFrame, LabelledFrame]:
        k = int(rng.integers(len(self.scenes)))
        if self.scenes[k][1] >= self.frames_per_scene:
            self.scenes[k] = self._new_scene()
        entry = self.scenes[k]
        scene, key = entry[0], entry[2]
        gap = int(rng.integers(1, max_gap + 1))
        for _ in range(int(rng.integers(0, 4))):
            scene.next_frame(render=False)
        a = self._labelled(scene, key)
        for _ in range(gap - 1):
            scene.next_frame(render=False)
        b = self._labelled(scene, key)
        entry[1] += gap + 1
        return (a, b) if rng.random() < 0.5 else (b, a)


# ----------------------------------------------------------------------------- on disk

@dataclass
class FrameLabels:
    """Labels of one frame (see :class:`LabelledFrame` for the fields)."""

    boxes_xywh: NDArray[np.float64]
    ids: NDArray[np.int64]
    classes: NDArray[np.int64]
    visibility: NDArray[np.float32]
    ignore_xywh: NDArray[np.float64]


@dataclass
class DiskSequence:
    """One annotated sequence: frame number -> image path and labels."""

    key: str
    images: dict[int, Path]
    labels: dict[int, FrameLabels]
    categories: frozenset[int] = ALL_CATEGORIES
    frames: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.frames = sorted(self.images)

    def frame(self, number: int) -> LabelledFrame:
        image = cv2.imread(str(self.images[number]), cv2.IMREAD_COLOR)
        if image is None:
            raise AmotError(f"cannot read image {self.images[number]}")
        lab = self.labels.get(number) or _empty_labels()
        return LabelledFrame(image, lab.boxes_xywh, lab.ids, lab.classes, lab.visibility, lab.ignore_xywh,
                             self.key, self.categories)


def _empty_labels() -> FrameLabels:
    z4 = np.zeros((0, 4), np.float64)
    return FrameLabels(z4, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32), z4.copy())


class DiskSource:
    """Sequences on disk; a pair is drawn from a sequence chosen in proportion to its length."""

    def __init__(self, name: str, sequences: list[DiskSequence]) -> None:
        if not sequences:
            raise AmotError(f"{name}: no sequences found")
        self.name, self.sequences = name, sequences
        lengths = np.array([len(s.frames) for s in sequences], np.float64)
        self.p = lengths / lengths.sum()

    def pair(self, rng: np.random.Generator, max_gap: int) -> tuple[LabelledFrame, LabelledFrame]:
        seq = self.sequences[int(rng.choice(len(self.sequences), p=self.p))]
        n = len(seq.frames)
        i = int(rng.integers(n))
        gap = min(int(rng.integers(1, max_gap + 1)), max(n - 1, 0))
        j = i + gap if i + gap < n else i - gap
        j = min(max(j, 0), n - 1)
        return seq.frame(seq.frames[i]), seq.frame(seq.frames[j])


def list_images(folder: Path) -> dict[int, Path]:
    """frame number (the last run of digits in the file name) -> path, for a folder of images."""
    out: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in IMAGE_EXT:
            continue
        m = re.search(r"(\d+)\D*$", p.stem)
        if m is None:
            raise AmotError(f"{p}: image name carries no frame number")
        out[int(m.group(1))] = p
    if not out:
        raise AmotError(f"{folder}: no images ({', '.join(IMAGE_EXT)})")
    return out


def _check(path: Path, lines: NDArray[np.int64], bad: NDArray[np.bool_], what: str) -> None:
    if bad.any():
        raise InputFormatError(f"{path}:{int(lines[int(np.argmax(bad))])}: {what}")


def _codes(path: Path, lines: NDArray[np.int64], values: NDArray[np.float64], name: str,
           table: dict[int, float]) -> NDArray[np.float64]:
    """Map integer codes through ``table``; anything else is an error naming the line."""
    ok = np.isin(values, list(table))
    _check(path, lines, ~ok, f"{name} must be one of {sorted(table)}, got "
                             f"{values[~ok][0] if (~ok).any() else ''}")
    return np.array([table[int(v)] for v in values], np.float64)


def group_frames(path: Path, lines: NDArray[np.int64], frames: NDArray[np.int64], ids: NDArray[np.int64],
                 boxes: NDArray[np.float64], classes: NDArray[np.int64], vis: NDArray[np.float64],
                 ignore: NDArray[np.bool_], images: dict[int, Path]) -> dict[int, FrameLabels]:
    """Rows (N,) -> per-frame labels; checks that every annotated frame has an image and that an
    id occurs at most once per frame."""
    _check(path, lines, ~np.isin(frames, list(images)), "frame has no image in the sequence folder")
    obj = ~ignore
    _check(path, lines, obj & (ids < 0), "object id must be >= 0")
    key = frames[obj] * (int(ids.max(initial=0)) + 1) + ids[obj]
    uniq, counts = np.unique(key, return_counts=True)
    if (counts > 1).any():
        rows = np.flatnonzero(obj)[key == uniq[counts > 1][0]]
        dup = rows[np.argsort(lines[rows])[1]]  # the second line that has it
        raise InputFormatError(f"{path}:{int(lines[dup])}: id {int(ids[dup])} occurs twice in frame {int(frames[dup])}")
    out: dict[int, FrameLabels] = {}
    for f in np.unique(frames).tolist():
        o, g = obj & (frames == f), ignore & (frames == f)
        out[f] = FrameLabels(boxes[o], ids[o], classes[o], vis[o].astype(np.float32), boxes[g])
    return out


def read_visdrone_sequence(ann: Path, image_folder: Path, key: str) -> DiskSequence:
    images = list_images(image_folder)
    v, lines = parse_table(ann, allowed_cols=(10,), defaults=(0,) * 10)
    cat, score = v[:, 7], v[:, 6]
    _check(ann, lines, (cat != np.floor(cat)) | (cat < 0) | (cat > 11), "category must be an integer 0..11")
    _check(ann, lines, ~np.isin(score, (0, 1)), "score must be 0 or 1 in an annotation file")
    occ = _codes(ann, lines, v[:, 9], "occlusion", {0: 1.0, 1: 0.75, 2: 0.35})
    trunc = _codes(ann, lines, v[:, 8], "truncation", {0: 1.0, 1: 0.75})
    ignore = (cat == 0) | (cat == 11) | (score == 0)
    labels = group_frames(ann, lines, v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          cat.astype(np.int64), occ * trunc, ignore, images)
    return DiskSequence(key, images, labels)


def read_uavdt_sequence(whole: Path, image_folder: Path, key: str) -> DiskSequence:
    images = list_images(image_folder)
    v, lines = parse_table(whole, allowed_cols=(9,), defaults=(0,) * 9)
    cat = _codes(whole, lines, v[:, 8], "category (car 1, truck 2, bus 3)", {k: float(u) for k, u in UAVDT_TO_VISDRONE.items()})
    occ = _codes(whole, lines, v[:, 7], "occlusion", {1: 1.0, 2: 0.85, 3: 0.5, 4: 0.15})
    oov = _codes(whole, lines, v[:, 6], "out-of-view", {1: 1.0, 2: 0.85, 3: 0.6})
    frames, ids, boxes = v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6]
    ignore = np.zeros(len(v), bool)
    ign_path = whole.with_name(whole.name.replace("_gt_whole.txt", "_gt_ignore.txt"))
    if ign_path.exists():
        g, glines = parse_table(ign_path, allowed_cols=(9,), defaults=(0,) * 9)
        _check(ign_path, glines, ~np.isin(g[:, 0], list(images)), "frame has no image in the sequence folder")
        frames = np.concatenate([frames, g[:, 0].astype(np.int64)])
        ids = np.concatenate([ids, np.full(len(g), -1, np.int64)])
        boxes = np.concatenate([boxes, g[:, 2:6]])
        cat, occ, oov = (np.concatenate([a, np.zeros(len(g))]) for a in (cat, occ, oov))
        ignore = np.concatenate([ignore, np.ones(len(g), bool)])
        lines = np.concatenate([lines, glines])
    labels = group_frames(whole, lines, frames, ids, boxes, cat.astype(np.int64), occ * oov, ignore, images)
    return DiskSequence(key, images, labels, frozenset(UAVDT_TO_VISDRONE.values()))


def read_mot_sequence(gt: Path, image_folder: Path, key: str, mot_classes: str = "visdrone") -> DiskSequence:
    images = list_images(image_folder)
    v, lines = parse_table(gt, allowed_cols=range(6, 11), defaults=(0, 0, 0, 0, 0, 0, 1, -1, -1))
    cls, flag, vis = v[:, 7], v[:, 6], v[:, 8]
    if mot_classes == "mot17":
        table = {k: float(c) for k, c in MOT17_TO_VISDRONE.items()} | {-1: 1.0}
        cls = _codes(gt, lines, cls, "MOT17 class", table)
        categories = frozenset({1, 3, 4, 10})
    else:
        _check(gt, lines, (cls != np.floor(cls)) | (cls < -1) | (cls > 11),
               "class must be a VisDrone category 0..11 (or -1 for pedestrian)")
        cls = np.where(cls == -1, 1, cls)
        categories = ALL_CATEGORIES
    vis = np.where(vis == -1, 1.0, vis)
    _check(gt, lines, (vis < 0) | (vis > 1), "visibility must be in [0, 1] (or -1)")
    ignore = (cls == 0) | (cls == 11) | (flag == 0)
    labels = group_frames(gt, lines, v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          cls.astype(np.int64), vis, ignore, images)
    return DiskSequence(key, images, labels, categories)


def detect_layout(root: Path) -> str:
    """'visdrone', 'uavdt' or 'mot' for a data folder; an error says what was expected."""
    if (root / "sequences").is_dir() and (root / "annotations").is_dir():
        return "visdrone"
    if any(root.glob("GT/*_gt_whole.txt")) or any(root.glob("*_gt_whole.txt")):
        return "uavdt"
    if (root / "gt" / "gt.txt").exists() or any(root.glob("*/gt/gt.txt")) or any(root.glob("*/*/gt/gt.txt")):
        return "mot"
    raise AmotError(f"{root}: not a VisDrone-MOT (sequences/ + annotations/), UAVDT (GT/*_gt_whole.txt) "
                    "or MOTChallenge (<seq>/img1/ + <seq>/gt/gt.txt) folder")


def open_data_dir(root: str | Path, mot_classes: str = "visdrone") -> DiskSource:
    """All sequences under ``root`` in the layout it has (see :func:`detect_layout`)."""
    root = Path(root)
    if not root.is_dir():
        raise AmotError(f"--data {root}: no such folder")
    layout = detect_layout(root)
    seqs: list[DiskSequence] = []
    if layout == "visdrone":
        orphans = sorted(a.stem for a in (root / "annotations").glob("*.txt")
                         if not (root / "sequences" / a.stem).is_dir())
        if orphans:
            raise AmotError(f"{root / 'annotations' / (orphans[0] + '.txt')}: no image folder "
                            f"{root / 'sequences' / orphans[0]}" + (f" ({len(orphans)} such annotation files)"
                                                                  if len(orphans) > 1 else ""))
        for folder in sorted(p for p in (root / "sequences").iterdir() if p.is_dir()):
            ann = root / "annotations" / f"{folder.name}.txt"
            if not ann.exists():
                raise AmotError(f"sequence {folder} has no annotation file {ann}")
            seqs.append(read_visdrone_sequence(ann, folder, f"{root}:{folder.name}"))
    elif layout == "uavdt":
        for whole in sorted(list(root.glob("GT/*_gt_whole.txt")) + list(root.glob("*_gt_whole.txt"))):
            name = whole.name[: -len("_gt_whole.txt")]
            cands = [root / "UAV-benchmark-M" / name, root / name]
            folder = next((c for c in cands if c.is_dir()), None)
            if folder is None:
                raise AmotError(f"{whole}: no image folder for sequence {name} (looked for "
                                f"{cands[0]} and {cands[1]})")
            seqs.append(read_uavdt_sequence(whole, folder, f"{root}:{name}"))
    else:
        gts = sorted({*root.glob("gt/gt.txt"), *root.glob("*/gt/gt.txt"), *root.glob("*/*/gt/gt.txt")})
        for gt in gts:
            seq_dir = gt.parent.parent
            if not (seq_dir / "img1").is_dir():
                raise AmotError(f"{gt}: the sequence has no img1/ folder")
            seqs.append(read_mot_sequence(gt, seq_dir / "img1", f"{root}:{seq_dir.name}", mot_classes))
    return DiskSource(f"{layout}:{root}", seqs)
