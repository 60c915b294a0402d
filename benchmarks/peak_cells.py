"""Where a CenterNet model's boxes go wrong: the peak's cell, or the box regressed there.

    python benchmarks/peak_cells.py --model models/amot-synth-s-int8.onnx --preset hard \
        --num-seqs 10 --frames 40 --seed 3000

For every evaluated object (visible enough, outside ignored regions; the scenes are
``benchmarks/detection_ap.py``'s) it takes the peaks of the object's class above 0.4 (the
tracker's ``high_thresh``; 3x3 peak NMS, as the decoder does) and the box each gives, and
asks:

- **found**: some box has IoU >= 0.5 with it (the best box per object; no one-to-one
  matching, so the counts are not ``detection_ap.py``'s miss causes);
- **misplaced**: the best box has IoU 0.1-0.5; then whether that box's peak is in the object's
  centre cell or one off, and whether the box the model regresses *at the centre cell* would
  have IoU >= 0.5 (so a peak in the right cell would have found it); and whether an
  off-centre peak's box fits another evaluated object of the class better (two objects
  within one 3x3 peak window give one peak);
- **none**: no box of its class with IoU >= 0.1 above 0.4.

Of the found objects it also counts those found from a peak outside the centre cell, and over
all objects how often the box regressed at the centre cell, and at each of the 4 cells next to
it, has IoU >= 0.5 with the object (whatever the heatmap says there). This is
what ``amot train --neighbour-box-weight`` acts on: a peak one cell off gives the object's box
only if the regression there was trained to point back at the centre.

Writes ``--out`` .json and .md (default ``benchmarks/results/peak_cells``).
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
from collections import Counter
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.detect.heads.centernet import cell_boxes, peak_nms  # noqa: E402
from amot_cli.detect.model_meta import VISDRONE_NAME  # noqa: E402
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.metrics.detection import iou_xyxy  # noqa: E402
from amot_cli.metrics.preprocess import kept_outside_regions  # noqa: E402
from benchmarks.common import model_labels  # noqa: E402
from benchmarks.report import report_path  # noqa: E402
from benchmarks.detection_ap import HIGH, load_frames  # noqa: E402

COUNTS = ("objects", "found", "found off-centre", "misplaced", "misplaced, peak off-centre",
          "misplaced off-centre, box fits a neighbour better", "misplaced, centre-cell box IoU >= 0.5", "none",
          "centre-cell boxes IoU >= 0.5", "4-neighbour cells", "4-neighbour boxes IoU >= 0.5")
STEPS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])


def frame_counts(out: dict[str, np.ndarray], hm_sigmoid: bool, channel_of: dict[int, int], stride: int,
                 gt_in_xyxy: np.ndarray, gt_classes: np.ndarray, wh_format: str = "wh") -> Counter:
    """One frame: outputs (batch 1) and its evaluated objects (N, 4) in input px -> counts per class."""
    hm = out["hm"][0] if hm_sigmoid else 1 / (1 + np.exp(-out["hm"][0]))
    peaks = peak_nms(np.ascontiguousarray(hm, np.float32))
    h, w = hm.shape[1:]
    reg, size = out["reg"][0].reshape(2, -1), out["wh"][0].reshape(out["wh"].shape[1], -1)

    def boxes_at(cells_xy: np.ndarray) -> np.ndarray:
        """(N, 2) cells x, y -> (N, 4) the boxes regressed there, input px (the decoder's rule)."""
        return cell_boxes(cells_xy[:, 1] * w + cells_xy[:, 0], w, reg, size, wh_format) * stride

    c = Counter()
    for cat in np.unique(gt_classes):
        ch = channel_of.get(int(cat))
        if ch is None:
            continue
        name = VISDRONE_NAME[int(cat)]
        ys, xs = np.nonzero(peaks[ch] > HIGH)
        peak_xy = np.c_[xs, ys]
        boxes = boxes_at(peak_xy)
        objs = gt_in_xyxy[gt_classes == cat]
        centre = np.c_[np.clip(((objs[:, 0] + objs[:, 2]) / 2 / stride).astype(int), 0, w - 1),
                       np.clip(((objs[:, 1] + objs[:, 3]) / 2 / stride).astype(int), 0, h - 1)]
        at_centre = np.diag(iou_xyxy(objs, boxes_at(centre)))
        c[(name, "centre-cell boxes IoU >= 0.5")] += int((at_centre >= 0.5).sum())
        for step in STEPS:  # the boxes regressed one cell off each centre
            cells = centre + step
            inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
            if inside.any():
                near = np.diag(iou_xyxy(objs[inside], boxes_at(cells[inside])))
                c[(name, "4-neighbour cells")] += int(inside.sum())
                c[(name, "4-neighbour boxes IoU >= 0.5")] += int((near >= 0.5).sum())
        iou = iou_xyxy(objs, boxes) if len(boxes) else np.zeros((len(objs), 0))
        for i in range(len(objs)):
            c[(name, "objects")] += 1
            best = int(np.argmax(iou[i])) if iou.shape[1] else -1
            top = iou[i, best] if best >= 0 else 0.0
            off = best >= 0 and bool((peak_xy[best] != centre[i]).any())
            if top >= 0.5:
                c[(name, "found")] += 1
                c[(name, "found off-centre")] += off
            elif top >= 0.1:
                c[(name, "misplaced")] += 1
                c[(name, "misplaced, peak off-centre")] += off
                # that box is another evaluated object's of the class: two objects, one peak
                others = np.delete(iou[:, best], i)
                c[(name, "misplaced off-centre, box fits a neighbour better")] += off and bool((others > top).any())
                c[(name, "misplaced, centre-cell box IoU >= 0.5")] += bool(at_centre[i] >= 0.5)
            else:
                c[(name, "none")] += 1
    return c


def evaluate(model: str, frames, threads: int) -> dict:
    det = OnnxDetector(model, threads=threads, min_score=0.05)
    meta = det.meta
    channel_of = {int(cat): ch for ch, cat in enumerate(meta.category_ids)}
    total = Counter()
    for image, f, min_vis, _ in frames:
        tensor, lb = det.preprocess(image)
        out = det.run(tensor)
        gt = f.boxes_xywh.astype(np.float64).reshape(-1, 4)
        _, g = kept_outside_regions(np.zeros((0, 4)), gt, f.ignore_xywh)
        g &= f.visibility >= min_vis
        xyxy = np.c_[gt[g, :2], gt[g, :2] + gt[g, 2:]] * lb.ratio + [lb.pad_x, lb.pad_y, lb.pad_x, lb.pad_y]
        total += frame_counts(out, meta.hm_sigmoid, channel_of, meta.stride, xyxy, f.classes[g], meta.wh_format)
    names = sorted({n for n, _ in total})
    return {"model": model, "counts": {n: {k: total[(n, k)] for k in COUNTS} for n in names}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", required=True)
    ap.add_argument("--preset", default="hard")
    ap.add_argument("--num-seqs", type=int, default=10)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=3000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/peak_cells"))
    args = ap.parse_args()
    frames = list(load_frames(args.preset, args.seed, args.num_seqs, args.frames))
    rows = [evaluate(m, frames, args.threads) for m in args.model]
    result = {"date": dt.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "command": "python " + " ".join(sys.argv), "preset": args.preset, "seed": args.seed,
              "num_seqs": args.num_seqs, "frames_per_seq": args.frames, "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_path(args.out, ".json").write_text(json.dumps(result, indent=2) + "\n")
    label = model_labels([r["model"] for r in rows])
    lines = [f"Peaks above {HIGH} and their boxes on {args.num_seqs} x {args.frames} frames of `--preset "
             f"{args.preset}` (seed {args.seed}); {result['date']}, {result['machine']}", "",
             f"`{result['command']}`", "",
             "(per object, its best box of its class: found IoU >= 0.5, misplaced 0.1-0.5, none below; "
             "\"off-centre\": that box's peak is not in the object's centre cell; \"centre-cell box\": the box "
             "the model regresses at the centre cell)", "",
             "| model | class | " + " | ".join(COUNTS) + " |", "|---" * (len(COUNTS) + 2) + "|"]
    for r in rows:
        for name, v in r["counts"].items():
            lines.append(f"| {label[r['model']]} | {name} | " + " | ".join(str(v[k]) for k in COUNTS) + " |")
    report_path(args.out, ".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
