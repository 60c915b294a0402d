"""Write synthetic sequences to disk in the layouts real UAV data sets use (+ optional video).

``mot`` (MOTChallenge, the default): ``OUT/<seq>/img1/000001.jpg``, ``OUT/<seq>/gt/gt.txt``
(``frame,id,x,y,w,h,flag,class,visibility``; flag 0 = too hidden to evaluate; ignored regions
as rows of class 0 with id -1), ``OUT/<seq>/seqinfo.ini``.

``visdrone`` (VisDrone2019-MOT): ``OUT/sequences/<seq>/0000001.jpg`` and
``OUT/annotations/<seq>.txt`` with ``frame,id,x,y,w,h,score,category,truncation,occlusion``
(score 0 = ignored in evaluation; ignored regions as category 0 with id -1; truncation 0;
occlusion 0 / 1 / 2 for visibility 1 / [0.5, 1) / below 0.5).

``uavdt`` (UAVDT-M): ``OUT/UAV-benchmark-M/<seq>/img000001.jpg``,
``OUT/GT/<seq>_gt_whole.txt`` with ``frame,id,x,y,w,h,out_of_view,occlusion,category``
(car 1, truck 2, bus 3; vans are cars and pedestrians are not annotated, as in UAVDT;
out-of-view 1; occlusion 1 / 2 / 3 / 4 for visibility 1 / [0.7, 1) / [0.3, 0.7) / below 0.3)
and the ignored regions in ``OUT/GT/<seq>_gt_ignore.txt`` (same columns, id -1).

Every layout may also get ``OUT/<seq>.mp4``. A sequence's images are built in a hidden
temporary folder and renamed when complete; annotation files are written atomically.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.errors import AmotError
from amot_cli.io.mot_text import MotTable, atomic_write_text, write_mot
from amot_cli.io.video_writer import H264Writer
from amot_cli.synth.presets import SceneConfig, get_preset
from amot_cli.synth.scene import SynthFrame, SyntheticScene

SEQINFO = """[Sequence]
name={name}
imDir=img1
frameRate={fps:g}
seqLength={frames}
imWidth={width}
imHeight={height}
imExt=.jpg
"""

LAYOUTS = ("mot", "visdrone", "uavdt")
UAVDT_CATEGORY = {4: 1, 5: 1, 6: 2, 9: 3}  # VisDrone category id -> UAVDT category


def sequence_seed(seed: int, index: int) -> int:
    """The scene seed of sequence ``index`` of a run with ``seed`` (stable across versions)."""
    return seed * 1_000_003 + index


def sequence_name(preset: str, seed: int, index: int) -> str:
    return f"synth-{preset}-s{seed}-{index:02d}"


@dataclass
class WrittenSequence:
    name: str
    path: Path  # the sequence's image folder's parent for ``mot``, its image folder otherwise
    frames: int
    objects: int
    video: Path | None


def gt_rows(f: SynthFrame, min_visibility: float) -> MotTable:
    """One frame's gt.txt rows: its N objects (flag 1 where visibility >= min_visibility,
    else 0) and then its K ignored regions (id -1, class 0, flag 0)."""
    n, k = len(f.ids), len(f.ignore_xywh)
    return MotTable(
        frames=np.full(n + k, f.frame, np.int32),
        ids=np.concatenate([f.ids, np.full(k, -1)]).astype(np.int32),
        boxes_xywh=np.concatenate([f.boxes_xywh, f.ignore_xywh]).astype(np.float64),
        scores=np.concatenate([(f.visibility >= min_visibility).astype(np.float32),
                               np.zeros(k, np.float32)]),
        classes=np.concatenate([f.classes, np.zeros(k, np.int64)]).astype(np.int32),
        visibility=np.concatenate([f.visibility, np.ones(k, np.float32)]).astype(np.float32))


def image_dir(out_dir: Path, layout: str, name: str) -> Path:
    """Where a sequence's frames go in ``layout``."""
    return {"mot": out_dir / name / "img1", "visdrone": out_dir / "sequences" / name,
            "uavdt": out_dir / "UAV-benchmark-M" / name}[layout]


def image_name(layout: str, frame: int) -> str:
    return {"mot": f"{frame:06d}.jpg", "visdrone": f"{frame:07d}.jpg", "uavdt": f"img{frame:06d}.jpg"}[layout]


def _bins(values: NDArray[np.float32], edges: tuple[float, ...], codes: tuple[int, ...]) -> NDArray[np.int64]:
    """codes[k] for values in [edges[k], edges[k-1]) with edges descending (first: >= edges[0])."""
    out = np.full(len(values), codes[-1], np.int64)
    for edge, code in reversed(list(zip(edges, codes))):
        out[values >= edge] = code
    return out


def _lines(cols: list[NDArray]) -> str:
    """One CSV line per row of the given (N,) columns (floats with 2 decimals, ints as ints)."""
    rows = []
    for vals in zip(*cols):
        rows.append(",".join(f"{v:.2f}".rstrip("0").rstrip(".") if isinstance(v, float) else str(v)
                             for v in (x.item() for x in vals)))
    return "\n".join(rows) + ("\n" if rows else "")


def write_annotations(out_dir: Path, layout: str, name: str, gt: MotTable, seq_dir: Path,
                      fps: float, frames: int, size: tuple[int, int]) -> None:
    """Write the ground truth ``gt`` (ignored regions: class 0, id -1) in ``layout``."""
    region = gt.classes == 0
    xywh = [gt.boxes_xywh[:, k].astype(np.float64) for k in range(4)]
    if layout == "mot":
        write_mot(seq_dir / "gt" / "gt.txt", gt, kind="gt")
        (seq_dir / "seqinfo.ini").write_text(SEQINFO.format(name=name, fps=fps, frames=frames,
                                                            width=size[0], height=size[1]))
    elif layout == "visdrone":
        occ = np.where(region, 0, _bins(gt.visibility, (0.999, 0.5), (0, 1, 2)))
        cols = [gt.frames.astype(np.int64), gt.ids.astype(np.int64), *xywh,
                (gt.scores > 0).astype(np.int64), gt.classes.astype(np.int64),
                np.zeros(len(gt), np.int64), occ]
        order = np.lexsort((gt.ids, gt.frames))
        atomic_write_text(out_dir / "annotations" / f"{name}.txt", _lines([c[order] for c in cols]))
    else:
        cat = np.array([UAVDT_CATEGORY.get(int(c), 0) for c in gt.classes], np.int64)
        keep = (cat > 0) & ~region
        occ = _bins(gt.visibility, (0.999, 0.7, 0.3), (1, 2, 3, 4))
        for suffix, rows, category in (("whole", keep, cat), ("ignore", region, np.full(len(gt), -1))):
            idx = np.flatnonzero(rows)[np.lexsort((gt.ids[rows], gt.frames[rows]))]
            cols = [gt.frames.astype(np.int64), gt.ids.astype(np.int64), *xywh,
                    np.where(region, -1, 1), np.where(region, -1, occ), category]
            atomic_write_text(out_dir / "GT" / f"{name}_gt_{suffix}.txt", _lines([c[idx] for c in cols]))


def write_sequence(out_dir: Path, name: str, cfg: SceneConfig, scene_seed: int, frames: int,
                   size: tuple[int, int], fps: float, video: bool, overwrite: bool,
                   layout: str = "mot") -> WrittenSequence:
    if layout not in LAYOUTS:
        raise AmotError(f"unknown layout {layout!r} (choose from {', '.join(LAYOUTS)})")
    images = image_dir(out_dir, layout, name)
    final = images.parent if layout == "mot" else images  # the folder renamed into place
    if final.exists() and not overwrite:
        raise AmotError(f"{final} exists (use --overwrite)")
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp_images = tmp / "img1" if layout == "mot" else tmp
    tmp_images.mkdir(parents=True)
    scene = SyntheticScene(cfg, scene_seed, size, fps)
    rows: list[MotTable] = []
    writer = H264Writer(out_dir / f"{name}.mp4", fps) if video else None
    try:
        for _ in range(frames):
            f = scene.next_frame()
            cv2.imwrite(str(tmp_images / image_name(layout, f.frame)), f.image_bgr,
                        [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_q])
            if writer is not None:
                writer.write(f.image_bgr)
            rows.append(gt_rows(f, cfg.min_visibility))
        gt = MotTable.concat(rows)
        write_annotations(out_dir, layout, name, gt, tmp, fps, frames, size)
        if writer is not None:
            writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return WrittenSequence(name, final, frames, int(len(np.unique(gt.ids[gt.ids > 0]))),
                           out_dir / f"{name}.mp4" if video else None)


def write_sequences(out_dir: str | Path, num_seqs: int, frames: int, seed: int, preset: str = "uav",
                    size: tuple[int, int] = (1280, 720), fps: float = 30.0, video: bool = False,
                    overwrite: bool = False, layout: str = "mot") -> list[WrittenSequence]:
    """Write ``num_seqs`` sequences of ``frames`` frames; the same arguments give identical files."""
    cfg = get_preset(preset)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [write_sequence(out, sequence_name(preset, seed, k), cfg, sequence_seed(seed, k), frames,
                           size, fps, video, overwrite, layout) for k in range(num_seqs)]
