"""Write synthetic sequences to disk in the MOTChallenge layout (+ optional H.264 video).

``OUT_DIR/<seq>/img1/000001.jpg``, ``OUT_DIR/<seq>/gt/gt.txt``
(``frame,id,x,y,w,h,flag,class,visibility``; flag 0 = too hidden to evaluate; ignored regions
as rows of class 0 with id -1), ``OUT_DIR/<seq>/seqinfo.ini``, and ``OUT_DIR/<seq>.mp4``.
A sequence is built in a hidden temporary folder and renamed when complete.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from amot_cli.errors import AmotError
from amot_cli.io.mot_text import MotTable, write_mot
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


def sequence_seed(seed: int, index: int) -> int:
    """The scene seed of sequence ``index`` of a run with ``seed`` (stable across versions)."""
    return seed * 1_000_003 + index


def sequence_name(preset: str, seed: int, index: int) -> str:
    return f"synth-{preset}-s{seed}-{index:02d}"


@dataclass
class WrittenSequence:
    name: str
    path: Path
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


def write_sequence(out_dir: Path, name: str, cfg: SceneConfig, scene_seed: int, frames: int,
                   size: tuple[int, int], fps: float, video: bool, overwrite: bool) -> WrittenSequence:
    final = out_dir / name
    if final.exists() and not overwrite:
        raise AmotError(f"{final} exists (use --overwrite)")
    tmp = out_dir / f".{name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "img1").mkdir(parents=True)
    (tmp / "gt").mkdir()
    scene = SyntheticScene(cfg, scene_seed, size, fps)
    rows: list[MotTable] = []
    writer = H264Writer(out_dir / f"{name}.mp4", fps) if video else None
    try:
        for _ in range(frames):
            f = scene.next_frame()
            cv2.imwrite(str(tmp / "img1" / f"{f.frame:06d}.jpg"), f.image_bgr,
                        [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_q])
            if writer is not None:
                writer.write(f.image_bgr)
            rows.append(gt_rows(f, cfg.min_visibility))
        gt = MotTable.concat(rows)
        write_mot(tmp / "gt" / "gt.txt", gt, kind="gt")
        (tmp / "seqinfo.ini").write_text(SEQINFO.format(name=name, fps=fps, frames=frames,
                                                         width=size[0], height=size[1]))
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
                    overwrite: bool = False) -> list[WrittenSequence]:
    """Write ``num_seqs`` sequences of ``frames`` frames; the same arguments give identical files."""
    cfg = get_preset(preset)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [write_sequence(out, sequence_name(preset, seed, k), cfg, sequence_seed(seed, k), frames,
                           size, fps, video, overwrite) for k in range(num_seqs)]
