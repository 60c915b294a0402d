"""Write our per-frame detections (boxes, scores, classes, ReID embeddings) to one ``.npz``
per sequence, so that peer trackers in another venv (``peers_run.py``) track exactly the
detections and embeddings our tracker gets.

    python benchmarks/peers_export.py --npz-dir data/benchmarks/peers/npz [--model M] [--frames 80]

Arrays of ``<seq>.npz``: ``frames`` (N,) int32 1-based, ``boxes_xyxy`` (N, 4) float32 image px,
``scores`` (N,) float32, ``classes`` (N,) int32 VisDrone ids, ``embeddings`` (N, D) float32
(L2-normalised), plus ``num_frames``, ``fps``, ``image_hw`` and ``images`` (the ``img1``
folder, for trackers that want pixels). All detections above the detector's ``min_score``
(0.1) are stored; peers apply their own thresholds. ``frame_stride.py`` uses the same sink
inside its lockstep pass.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.detections import Detections, ReidFrame  # noqa: E402
from benchmarks import common  # noqa: E402

DEFAULT_NPZ_DIR = common.DEFAULT_DATA_DIR / "peers" / "npz"


class NpzSink:
    """A lockstep frame sink that stores every frame's detections of a sequence."""

    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        for stale in self.out_dir.glob("*.npz"):   # peers_run.py tracks every file here:
            stale.unlink()                         # only this run's sequences may be there
        self._chunks: list[tuple[np.ndarray, ...]] = []
        self._hw: tuple[int, int] = (0, 0)

    def begin(self, seq: common.BenchSeq) -> None:
        self._chunks = []

    def frame(self, number: int, dets: Detections, reid: ReidFrame, image_hw: tuple[int, int]) -> None:
        self._hw = image_hw
        self._chunks.append((np.full(len(dets), number, np.int32), dets.boxes_xyxy, dets.scores,
                             dets.classes, dets.embeddings))

    def end(self, seq: common.BenchSeq) -> None:
        cols = [np.concatenate(c) for c in zip(*self._chunks)] if self._chunks else [
            np.zeros(0, np.int32), np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
            np.zeros(0, np.int32), np.zeros((0, 128), np.float32)]
        np.savez(self.out_dir / f"{seq.name}.npz", frames=cols[0], boxes_xyxy=cols[1].astype(np.float32),
                 scores=cols[2].astype(np.float32), classes=cols[3].astype(np.int32),
                 embeddings=cols[4].astype(np.float32), num_frames=np.int32(seq.num_frames),
                 fps=np.float32(seq.fps), image_hw=np.array(self._hw, np.int32),
                 images=np.array(str(seq.path / "img1")))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common.add_common_args(ap)
    ap.add_argument("--npz-dir", default=str(DEFAULT_NPZ_DIR))
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    seqs = common.load_splits(args)
    common.run_lockstep(seqs, common.make_detector(args), [], [NpzSink(args.npz_dir)])
    print(f"wrote {len(seqs)} files to {args.npz_dir}")


if __name__ == "__main__":
    main()
