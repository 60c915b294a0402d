"""Whole-map ReID diagnostic of contract ONNX models: what AMC's forward query sees.

    python benchmarks/reid.py models/amot-synth-s.onnx [MORE.onnx ...] \
        --split uav:2000 --split hard:3000 --split uav:7000:4 --split hard:8000:4 --num-seqs 10 --frames 80

For every object visible (ground-truth visibility >= the preset's threshold) in frame t and
t + gap of held-out synthetic sequences (``amot synth --preset P --seed S`` rendered in memory,
JPEG round trip included), its unit embedding at its centre cell in t is searched over the
whole ``id`` map of t + gap: **self-localisation** = share whose best cell overlaps the object's
box; **identity accuracy** = share whose most similar object of t + gap (centre-cell
embeddings) is itself (see :mod:`amot_cli.metrics.reid`). Gaps 1 and 3 by default. Detection
AP50 per class is measured on the same frames. The default splits are the benchmarks' fixed
split (uav seed 2000, hard seed 3000); add new seeds with more ``--split``. Writes
``benchmarks/results/reid.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
from pathlib import Path

import cv2
import numpy as np

from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.metrics.reid import EvalFrame, ModelEvaluator
from amot_cli.synth import SyntheticScene, get_preset
from amot_cli.synth.writer import sequence_seed

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import model_labels  # noqa: E402
from benchmarks.report import report_path  # noqa: E402


def sequence_frames(preset: str, seed: int, index: int, frames: int):
    """The frames of ``amot synth --preset P --seed S`` sequence ``index`` as EvalFrames."""
    cfg = get_preset(preset)
    scene = SyntheticScene(cfg, sequence_seed(seed, index))
    for _ in range(frames):
        f = scene.next_frame()
        ok, buf = cv2.imencode(".jpg", f.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_q])
        yield EvalFrame(cv2.imdecode(buf, cv2.IMREAD_COLOR), f.boxes_xywh.astype(np.float64), f.ids, f.classes,
                        f.visibility >= cfg.min_visibility, f.ignore_xywh.astype(np.float64))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+")
    ap.add_argument("--split", action="append", default=None,
                    help="PRESET:SEED[:NUM_SEQS] (repeatable; NUM_SEQS defaults to --num-seqs)")
    ap.add_argument("--num-seqs", type=int, default=10)
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--gaps", default="1,3")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/reid"))
    args = ap.parse_args(argv)
    splits = []
    for text in args.split or ["uav:2000", "hard:3000"]:
        parts = text.split(":")
        splits.append((parts[0], int(parts[1]), int(parts[2]) if len(parts) > 2 else args.num_seqs))
    gaps = tuple(int(g) for g in args.gaps.split(","))
    dets = [OnnxDetector(m, threads=args.threads) for m in args.models]
    rows = []
    for preset, seed, num_seqs in splits:
        evals = [ModelEvaluator(lambda x, d=d: d.run(x), d.meta, gaps) for d in dets]
        for k in range(num_seqs):
            frames = list(sequence_frames(preset, seed, k, args.frames))
            for e in evals:
                e.add_sequence(frames)
        for m, e in zip(args.models, evals):
            rows.append({"model": m, "preset": preset, "seed": seed, "num_seqs": num_seqs, **e.result()})
            print(json.dumps(rows[-1]), flush=True)
    result = {"date": dt.datetime.now().isoformat(timespec="seconds"),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores", "command": "python " + " ".join(sys.argv),
              "num_seqs": args.num_seqs, "frames_per_seq": args.frames, "gaps": list(gaps), "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_path(args.out, ".json").write_text(json.dumps(result, indent=2) + "\n")
    classes = sorted({c for r in rows for c in r["ap50"]})
    head = " | ".join(f"loc g{g} | id g{g}" for g in gaps)
    lines = ["## ReID diagnostic: what AMC's whole-map query finds (`benchmarks/reid.py`)", "",
             f"Whole-map ReID diagnostic, {args.frames} frames per sequence; {result['date']}, "
             f"{result['machine']}", "", f"`{result['command']}`", "",
             f"| model | split | {head} | " + " | ".join(f"AP50 {c}" for c in classes) + " |",
             "|---" * (2 + 2 * len(gaps) + len(classes)) + "|"]
    label = model_labels(args.models)
    for r in rows:
        cells = " | ".join(f"{r['reid'][g]['self_localisation']:.3f} | {r['reid'][g]['identity_accuracy']:.3f}"
                           for g in gaps)
        lines.append(f"| {label[r['model']]} | {r['preset']}:{r['seed']} x {r['num_seqs']} | {cells} | "
                     + " | ".join(f"{r['ap50'].get(c, float('nan')):.3f}" for c in classes) + " |")
    report_path(args.out, ".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
