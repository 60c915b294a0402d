"""Synthetic UAV scenes with ground truth: for training the default model, testing the tracker,
and benchmarks. See :mod:`amot_cli.synth.presets` for the knobs."""
from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.synth.presets import PRESETS, SceneConfig, get_preset
from amot_cli.synth.render import RENDER_VERSION
from amot_cli.synth.scene import SynthFrame, SyntheticScene

__all__ = ["PRESETS", "RENDER_VERSION", "SceneConfig", "SynthFrame", "SyntheticScene", "get_preset", "iter_sequence",
           "render_frames"]


def iter_sequence(preset: str | SceneConfig = "uav", seed: int = 0, num_frames: int = 300,
                  size: tuple[int, int] = (1280, 720), fps: float = 30.0, render: bool = True,
                  jpeg: bool = False) -> Iterator[SynthFrame]:
    """Yield ``num_frames`` frames of one sequence. ``size`` is (width, height) px.

    ``render=False`` yields ground truth only (fast); ``jpeg=True`` passes each frame through a
    JPEG encode/decode at the scene's quality (what a frame written to disk would look like).
    """
    cfg = get_preset(preset) if isinstance(preset, str) else preset
    scene = SyntheticScene(cfg, seed, size, fps)
    for _ in range(num_frames):
        f = scene.next_frame(render=render)
        if jpeg and f.image_bgr is not None:
            ok, buf = cv2.imencode(".jpg", f.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_q])
            f.image_bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        yield f


def render_frames(preset: str = "uav", seed: int = 0, num_frames: int = 16,
                  size: tuple[int, int] = (1280, 720), stride: int = 5) -> list[NDArray[np.uint8]]:
    """``num_frames`` BGR frames of one sequence, every ``stride``-th frame (for calibration)."""
    frames = []
    for f in iter_sequence(preset, seed, num_frames * stride, size, jpeg=True):
        if (f.frame - 1) % stride == 0:
            frames.append(f.image_bgr)
    return frames
