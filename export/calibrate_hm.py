"""Per-class offsets on a JDE model's ``hm`` logits, fitted so each class's detections suit the
tracker's fixed score threshold.

    python -m export.calibrate_hm --model runs/new22/amot-synth-s-int8.onnx --also runs/new22/amot-synth-s.onnx

The tracker acts on detections scored above 0.4 (``high_thresh``, the paper's and FairMOT's;
it is not changed here). Training sets no operating point, and two models with the same AP50
can put different shares of a class above 0.4 (measured: ``models/README.md``, "an id head that
also reads the stride-8 neck"). This tool moves each class's operating point to the threshold
instead: on calibration scenes (``amot synth`` presets, seeds disjoint from every validation,
evaluation and tracking split), for each class it picks the offset delta on a grid that
maximises detection F1 (IoU 0.5, VOC matching, the AP benchmark's rules) when a detection is
kept iff ``sigmoid(logit + delta) > 0.4`` -- the same as keeping it iff its score is above
``sigmoid(logit(0.4) - delta)``, so one decode at a low threshold scores every delta. Ties go
to the smallest ``|delta|``. The offsets are added to the ``hm`` conv's bias (a float
initializer in the fp32 and int8 files alike; a per-class constant on the logits keeps each
class's ranking and so its AP50), and ``amot.source`` says so.

Only JDE contract models with a ``model.heads.hm.bias`` initializer and logits ``hm`` are
supported; anything else gets a one-line error.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import onnx
from onnx import numpy_helper

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.metrics.detection import APAccumulator
from export.onnx_export import save_atomic, set_metadata

HM_BIAS = "model.heads.hm.bias"
GRID = np.round(np.arange(-1.5, 1.5001, 0.05), 2)


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def best_offset(acc: APAccumulator, cls: int, threshold: float, grid=GRID) -> tuple[float, float, float]:
    """(delta, F1 at delta, F1 at 0) for class ``cls``: the grid offset of its logits that
    maximises F1 of the detections kept at ``threshold``; ties -> the smallest |delta|."""
    def f1(delta: float) -> float:
        tp, fp, n_gt = acc.counts_above(cls, 1.0 / (1.0 + math.exp(-(logit(threshold) - delta))))
        return 2.0 * tp / max(n_gt + tp + fp, 1)

    scored = sorted(((-round(f1(float(d)), 6), abs(float(d)), float(d)) for d in grid))
    return scored[0][2], -scored[0][0], f1(0.0)


def hm_bias_index(model: onnx.ModelProto) -> int:
    for i, init in enumerate(model.graph.initializer):
        if init.name == HM_BIAS:
            return i
    raise SystemExit(f"not a JDE contract model with a float {HM_BIAS} initializer: nothing to offset")


def apply_offsets(src: Path, dst: Path, offsets: dict[int, float], classes: tuple[str, ...], note: str) -> None:
    """Write ``src`` with ``offsets`` (class index -> logit offset) added to the ``hm`` bias and
    ``note`` appended to ``amot.source`` (atomically: a temporary name, then renamed)."""
    model = onnx.load(str(src))
    i = hm_bias_index(model)
    bias = numpy_helper.to_array(model.graph.initializer[i]).copy()
    if bias.shape != (len(classes),):
        raise SystemExit(f"{src}: {HM_BIAS} has shape {bias.shape}, not one value per class ({len(classes)})")
    for c, delta in offsets.items():
        bias[c] += np.float32(delta)
    model.graph.initializer[i].CopyFrom(numpy_helper.from_array(bias, HM_BIAS))
    old = next((p.value for p in model.metadata_props if p.key == "amot.source"), "")
    set_metadata(model, {"amot.source": f"{old}; {note}" if old else note})
    save_atomic(model, dst)


def fit_offsets(model: Path, frames, threshold: float, threads: int) -> tuple[dict[int, float], list[str]]:
    """Class index -> offset, and one report line per class, from ``frames``
    (``benchmarks.detection_ap.load_frames``)."""
    from benchmarks.detection_ap import evaluated

    det = OnnxDetector(model, threads=threads, min_score=0.05)
    acc = APAccumulator()
    for image, f, min_vis, _ in frames:
        tensor, lb = det.preprocess(image)
        d, _ = det.decode(det.run(tensor), lb, image.shape[:2])
        k, g, gt_xyxy = evaluated(d.boxes_xyxy, f)
        acc.add(d.boxes_xyxy[k], d.scores[k], d.classes[k], gt_xyxy, f.classes[g], (f.visibility < min_vis)[g])
    offsets, lines = {}, []
    for index, (name, cls) in enumerate(zip(det.meta.classes, det.meta.category_ids)):  # cls: the decoder's ids
        if acc.counts_above(cls, 0.0)[2] == 0:
            lines.append(f"{name}: no objects in the calibration scenes, offset 0")
            continue
        delta, f1, f1_0 = best_offset(acc, cls, threshold)
        offsets[index] = delta
        lines.append(f"{name}: offset {delta:+.2f}, F1 at {threshold} {f1_0:.3f} -> {f1:.3f}")
    return offsets, lines


def calibrate(model: Path, also: Sequence[Path] = (), out_dir: Path | None = None, presets: tuple[str, ...] = ("uav", "hard"),
              seed: int = 500, num_seqs: int = 6, frames: int = 40, threshold: float = 0.4, threads: int = 2) -> list[str]:
    """Fit the offsets on ``model`` (scenes of each preset, seed ``seed + 100 * index``) and write
    it and ``also`` with them (into ``out_dir``, or in place). Returns the report lines."""
    from benchmarks.detection_ap import load_frames

    for path in (model, *also):
        if not path.is_file():
            raise SystemExit(f"{path}: no such file")
        hm_bias_index(onnx.load(str(path), load_external_data=False))
    props = {p.key: p.value for p in onnx.load(str(model), load_external_data=False).metadata_props}
    classes = ModelMeta.from_props(props, str(model)).classes
    scenes = [f for k, p in enumerate(presets) for f in load_frames(p, seed + 100 * k, num_seqs, frames)]
    offsets, lines = fit_offsets(model, scenes, threshold, threads)
    shown = ", ".join(f"{classes[c]} {d:+.2f}" for c, d in offsets.items())
    note = (f"hm logit offsets {shown} (F1 at score > {threshold} on amot synth {'/'.join(presets)} "
            f"calibration scenes, seed {seed}, {num_seqs} x {frames} frames each; export.calibrate_hm)")
    for path in (model, *also):
        dst = (out_dir / path.name) if out_dir else path
        dst.parent.mkdir(parents=True, exist_ok=True)
        apply_offsets(path, dst, offsets, classes, note)
        lines.append(f"wrote {dst}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True, help="the file the offsets are fitted on (the int8 one)")
    ap.add_argument("--also", type=Path, action="append", default=[], help="another export of the same net to offset alike")
    ap.add_argument("--out-dir", type=Path, default=None, help="write here (default: rewrite the files in place)")
    ap.add_argument("--presets", default="uav,hard")
    ap.add_argument("--seed", type=int, default=500, help="calibration seeds: SEED + 100 * preset index")
    ap.add_argument("--num-seqs", type=int, default=6)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--threshold", type=float, default=0.4, help="the tracker's high_thresh")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    presets = tuple(p.strip() for p in args.presets.split(",") if p.strip())
    print("\n".join(calibrate(args.model, args.also, args.out_dir, presets, args.seed, args.num_seqs, args.frames,
                               args.threshold, args.threads)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
