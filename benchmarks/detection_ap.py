"""Detection AP50 per class and network latency of contract ONNX models on synthetic sequences.

    python benchmarks/detection_ap.py --model models/amot-synth-s.onnx --model models/amot-synth-s-int8.onnx \
        --preset uav --num-seqs 10 --frames 60 --seed 1000

The sequences are exactly those of ``amot synth OUT --preset uav --num-seqs 10 --seed 1000``
(rendered in memory, JPEG round-trip included). Writes ``benchmarks/results/detection_ap.json``
and ``.md``. Ground truth too hidden to evaluate (flag 0) is "difficult" (VOC rule); objects and
detections >= 50 % inside an ignored region are left out (the tracking evaluation's rule).

A second table takes the detections the tracker acts on (score > 0.4, its ``high_thresh``):
per class (``outcomes_at_threshold``) the recall there, each false positive's cause --
on an object of another class, a second box on an object already found, a partial box
(IoU 0.1-0.5 with some object), or background -- and each missed object's: a box of its class
with IoU >= 0.5 that scored at most 0.4, a box of another class above 0.4 with IoU >= 0.5, a box
of its class above 0.4 with IoU >= 0.1 that was not matched to it (too loose, or a neighbour's),
or no box.

The first table's "AP75" rows repeat it at IoU 0.75, and its "mean IoU" rows give the mean
IoU of the AP50 true positives scored above 0.4: how tight the boxes are, which AP50 does not see
and HOTA's DetA does.

The first table's "visible" rows repeat the AP50 with every object less than 75 % visible
counted as difficult too (``VISIBLE``), which separates what occluders and the image border
cost from what the look of an unhidden object costs. Its "objects >= 8 px" rows leave out the
objects under ``MIN_SIZE_PX`` (sqrt(w h) in network-input px, below) by COCO's size-range rule:
they count as difficult, and an unmatched detection under that size counts neither way. Its
"sharp frames" / "blurred frames" rows split the frames by whether the renderer motion-blurred
them (``SynthFrame.motion_blur_px``), each subset with its own AP.

A third table gives the recall by object size: each object's size is sqrt(w * h) of its box
in **network-input pixels** (after the letterbox; one stride-4 cell is 4 of them), binned by
``SIZE_EDGES_PX``; per class and bin, the recall above 0.4 and above 0.05 (the decoder's
``min_score`` here: what any threshold could reach, the AP's ceiling), from the same one-to-one
matching as the recall table, binned by the object's size. It shows how small an object the model can still find at a
given ``--input-size``.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from amot_cli.detect.model_meta import VISDRONE_NAME
from amot_cli.detect.onnx_model import OnnxDetector, parse_input_size
from amot_cli.metrics.detection import APAccumulator, iou_xyxy
from amot_cli.metrics.preprocess import boxes_inside_regions, kept_outside_regions
from amot_cli.synth import SyntheticScene, get_preset
from amot_cli.synth.writer import sequence_seed

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import model_labels  # noqa: E402
from benchmarks.report import report_path  # noqa: E402

VEHICLES = (4, 5, 6, 9)
HIGH = 0.4
VISIBLE = 0.75   # the "visible" AP rows: objects at least this visible (the others count neither way)
FP_CAUSES = ("other class", "duplicate", "partial box", "background")
MISS_CAUSES = ("score below", "other class", "misplaced box", "no box")   # the first that applies
CLASS_DOUBT = "score below, another class higher"   # of the "score below" misses, see outcomes_at_threshold
LOW = 0.05        # the decoder's min_score in this benchmark
SIZE_EDGES_PX = (4.0, 6.0, 7.0, 8.0, 10.0, 12.0, 16.0, 24.0, 32.0, 48.0)   # sqrt(w h) bins in network-input px
MIN_SIZE_PX = 8.0   # the "objects >= 8 px" AP row: two stride-4 cells, in network-input px


def input_side_px(xyxy, ratio: float) -> np.ndarray:
    """(M,) sqrt(w h) of each box in network-input pixels. xyxy (M, 4) original-image px;
    ratio: the letterbox's input px per image px."""
    b = np.asarray(xyxy, np.float64).reshape(-1, 4)
    return np.sqrt(np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)) * ratio


def size_bins(gt_xyxy, ratio: float) -> np.ndarray:
    """(M,) bin index 0..len(SIZE_EDGES_PX) of each object's sqrt(w h) in network-input pixels.
    gt_xyxy (M, 4) original-image px; ratio: the letterbox's input px per image px."""
    return np.searchsorted(SIZE_EDGES_PX, input_side_px(gt_xyxy, ratio), side="right")


def matchings(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult
              ) -> dict[str, tuple[Counter, np.ndarray]]:
    """``match_at_threshold`` above ``HIGH`` ("high") and above ``LOW`` ("low"): one matching per
    threshold per frame, shared by the recall table and the size table."""
    return {name: match_at_threshold(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult,
                                     min_score=min_score) for name, min_score in (("high", HIGH), ("low", LOW))}


def size_bin_counts(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult, gt_bins) -> Counter:
    """One frame's per-size-bin matches: counts keyed (class id, bin, "high" | "low", "tp" | "gt")
    of the non-difficult objects and of those matched by ``match_at_threshold`` above ``HIGH``
    and above ``LOW`` (one matching per threshold, the recall table's; then binned).
    Arrays as ``outcomes_at_threshold``'s; gt_bins (M,) int from ``size_bins``."""
    found = {name: m[1] for name, m in
             matchings(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult).items()}
    return binned_recall_counts(found, gt_classes, gt_difficult, gt_bins)


def binned_recall_counts(found: dict[str, np.ndarray], gt_classes, gt_difficult, gt_bins) -> Counter:
    """``size_bin_counts`` from the found flags (M,) bool that ``match_at_threshold`` returned
    per threshold name ("high", "low"), for a caller that has run those matchings already."""
    out: Counter = Counter()
    counted = ~np.asarray(gt_difficult, bool)
    keys = list(zip(np.asarray(gt_classes, int)[counted].tolist(), np.asarray(gt_bins, int)[counted].tolist()))
    for name, hits in found.items():
        for (c, b), hit in zip(keys, hits[counted].tolist()):
            out[(c, b, name, "gt")] += 1
            out[(c, b, name, "tp")] += hit
    return +out   # drop the zero counts


def size_bin_labels() -> list[str]:
    e = [f"{v:g}" for v in SIZE_EDGES_PX]
    return [f"< {e[0]}"] + [f"{a}-{b}" for a, b in zip(e, e[1:])] + [f">= {e[-1]}"]


def outcomes_at_threshold(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult,
                          min_score: float = HIGH) -> Counter:
    """The counts of ``match_at_threshold`` (see there)."""
    return match_at_threshold(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult, min_score)[0]


def match_at_threshold(det_xyxy, det_scores, det_classes, gt_xyxy, gt_classes, gt_difficult,
                       min_score: float = HIGH) -> tuple[Counter, np.ndarray]:
    """One frame's detections above ``min_score`` against its ground truth, VOC matching per
    class (score order, IoU >= 0.5, each object once; difficult objects neither count nor
    are missed). Returns counts keyed (class id, outcome): "tp", "gt" (non-difficult
    objects), a ``FP_CAUSES`` cause of a false positive, or "other class, also own": the
    "other class" false positives whose object was also found as its own class (a second
    peak of the wrong class, rather than the object called the wrong class); and for each
    non-difficult object left unmatched, "miss: " + the first ``MISS_CAUSES`` cause that
    applies (the detections at or below ``min_score`` count only for "score below"), and
    "score below, another class higher" for the "score below" misses on which a box of
    another class (IoU >= 0.5, any score) outscored the best box of its own: the class in doubt
    rather than the object.
    Also returns found (M,) bool: the objects matched (difficult ones included).
    det_xyxy (N, 4), det_scores (N,), det_classes (N,), gt_xyxy (M, 4) px, gt_classes (M,),
    gt_difficult (M,) bool."""
    out: Counter = Counter()
    gt_classes, gt_difficult = np.asarray(gt_classes), np.asarray(gt_difficult, bool)
    for c in gt_classes[~gt_difficult]:
        out[(int(c), "gt")] += 1
    det_scores, det_classes = np.asarray(det_scores), np.asarray(det_classes)
    high = det_scores > min_score
    keep = np.flatnonzero(high)
    keep = keep[np.argsort(-det_scores[keep], kind="stable")]
    iou_all = iou_xyxy(np.asarray(det_xyxy).reshape(-1, 4), np.asarray(gt_xyxy).reshape(-1, 4)) \
        if len(gt_classes) else np.zeros((len(det_scores), 0))
    iou = iou_all[keep]
    found = np.zeros(len(gt_classes), bool)
    wrong_class_on: list[tuple[int, int]] = []   # (detected class, object index)
    for row, k in enumerate(keep):
        c = int(det_classes[k])
        same = gt_classes == c
        free = np.flatnonzero(same & ~found & (iou[row] >= 0.5))
        if len(free):
            j = free[np.argmax(iou[row, free])]
            found[j] = True
            if not gt_difficult[j]:
                out[(c, "tp")] += 1
            continue
        if (same & (iou[row] >= 0.5)).any():
            cause = "duplicate"
        elif (~same & (iou[row] >= 0.5)).any():
            cause = "other class"
            wrong_class_on.append((c, int(np.argmax(np.where(~same, iou[row], -1.0)))))
        elif (iou[row] >= 0.1).any():
            cause = "partial box"
        else:
            cause = "background"
        out[(c, cause)] += 1
    for c, j in wrong_class_on:
        if found[j]:
            out[(c, "other class, also own")] += 1
    for j in np.flatnonzero(~found & ~gt_difficult):
        c = int(gt_classes[j])
        same, col = det_classes == c, iou_all[:, j]
        applies = {"score below": (same & ~high & (col >= 0.5)).any(),
                   "other class": (~same & high & (col >= 0.5)).any(),
                   "misplaced box": (same & high & (col >= 0.1)).any(), "no box": True}
        cause = next(k for k in MISS_CAUSES if applies[k])
        out[(c, "miss: " + cause)] += 1
        if cause == "score below" and (det_scores[~same & (col >= 0.5)].max(initial=-1.0)
                                       > det_scores[same & (col >= 0.5)].max()):
            out[(c, CLASS_DOUBT)] += 1
    return out, found


def scene_frames(preset: str, seed: int, num_seqs: int, frames: int):
    """(image (H, W, 3) BGR after the JPEG round trip, its ``SynthFrame``, the ``SyntheticScene``
    (its traffic state, as of this frame), sequence index) for the frames of ``amot synth OUT
    --preset PRESET --num-seqs NUM_SEQS --seed SEED``."""
    cfg = get_preset(preset)
    for k in range(num_seqs):
        scene = SyntheticScene(cfg, sequence_seed(seed, k))
        for _ in range(frames):
            f = scene.next_frame()
            ok, buf = cv2.imencode(".jpg", f.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_q])
            yield cv2.imdecode(buf, cv2.IMREAD_COLOR), f, scene, k


def load_frames(preset: str, seed: int, num_seqs: int, frames: int):
    """(image, ``SynthFrame``, the preset's min_visibility, sequence index): ``scene_frames``."""
    for image, f, scene, k in scene_frames(preset, seed, num_seqs, frames):
        yield image, f, scene.cfg.min_visibility, k


def evaluated(det_xyxy, frame):
    """One synthetic frame's (detections kept (N,) bool, objects kept (M,) bool, the kept objects'
    boxes (M', 4) x1 y1 x2 y2 px) for detection AP: ignored regions (``hard``'s parking lots)
    take the objects and detections >= 50 % inside them out of both counts, the tracking
    evaluation's rule. det_xyxy (N, 4) px; frame: a ``SyntheticScene`` frame."""
    gt = frame.boxes_xywh.astype(np.float64).reshape(-1, 4)
    k, g = kept_outside_regions(det_xyxy, gt, frame.ignore_xywh)
    return k, g, np.c_[gt[g, :2], gt[g, :2] + gt[g, 2:]]


def distinct_objects(frames) -> dict[str, int]:
    """Class name -> how many different objects (sequence, id) are evaluated at least once. The
    frames of one object are strongly correlated, so an AP over few distinct objects is noisy."""
    seen: set[tuple[int, int, int]] = set()
    for _, f, min_vis, k in frames:
        ok = (f.visibility >= min_vis) & ~boxes_inside_regions(f.boxes_xywh, f.ignore_xywh.reshape(-1, 4))
        seen.update(zip([k] * int(ok.sum()), f.ids[ok].tolist(), f.classes[ok].tolist()))
    return {VISDRONE_NAME[c]: n for c, n in sorted(Counter(c for _, _, c in seen).items())}


def evaluate(model: str, frames, threads: int, input_hw) -> dict:
    det = OnnxDetector(model, threads=threads, input_hw=input_hw, min_score=LOW)
    acc, acc_visible, causes, by_size = APAccumulator(), APAccumulator(), Counter(), Counter()
    acc75 = APAccumulator(iou_threshold=0.75)
    acc_min_size = APAccumulator()
    acc_by_blur = {"sharp": APAccumulator(), "blurred": APAccumulator()}
    frames_by_blur: Counter = Counter()
    net_ms = []
    for image, f, min_vis, _ in frames:
        tensor, lb = det.preprocess(image)
        t0 = time.perf_counter()
        out = det.run(tensor)
        net_ms.append((time.perf_counter() - t0) * 1000)
        d, _ = det.decode(out, lb, image.shape[:2])
        k, g, gt_xyxy = evaluated(d.boxes_xyxy, f)
        box, hidden = d.boxes_xyxy[k], (f.visibility < min_vis)[g]
        acc.add(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g], hidden)
        acc75.add(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g], hidden)
        acc_visible.add(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g], (f.visibility < VISIBLE)[g])
        acc_min_size.add(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g],
                         hidden | (input_side_px(gt_xyxy, lb.ratio) < MIN_SIZE_PX),
                         det_ignored=input_side_px(box, lb.ratio) < MIN_SIZE_PX)
        blur = "blurred" if f.motion_blur_px > 0 else "sharp"
        acc_by_blur[blur].add(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g], hidden)
        frames_by_blur[blur] += 1
        at = matchings(box, d.scores[k], d.classes[k], gt_xyxy, f.classes[g], hidden)
        causes.update(at["high"][0])
        by_size.update(binned_recall_counts({name: m[1] for name, m in at.items()}, f.classes[g], hidden,
                                            size_bins(gt_xyxy, lb.ratio)))
    ap_by_class, ap_visible_by_class = acc.result(), acc_visible.result()
    ap = named(ap_by_class)
    at_high = {VISDRONE_NAME[c]: {"gt": causes[(c, "gt")], "recall": round(causes[(c, "tp")] / max(causes[(c, "gt")], 1), 4),
                                  **{k: causes[(c, k)] for k in FP_CAUSES},
                                  "other class, also own": causes[(c, "other class, also own")],
                                  "missed": {k: causes[(c, "miss: " + k)] for k in MISS_CAUSES},
                                  CLASS_DOUBT: causes[(c, CLASS_DOUBT)]}
               for c in sorted({c for c, _ in causes})}
    veh = [v for c, v in ap_by_class.items() if c in VEHICLES]
    veh_visible = [v for c, v in ap_visible_by_class.items() if c in VEHICLES]
    return {"model": model, "input_hw": list(det.input_hw), "ap50": ap,
            "ap50_vehicles_mean": round(float(np.mean(veh)), 4) if veh else None,
            "ap50_visible": named(ap_visible_by_class),
            "ap50_visible_vehicles_mean": round(float(np.mean(veh_visible)), 4) if veh_visible else None,
            "ap75": named(acc75.result()),
            f"ap50_objects_min_{MIN_SIZE_PX:g}px": named(acc_min_size.result()),
            "ap50_by_motion_blur": {name: {"frames": frames_by_blur[name], "ap50": named(a.result())}
                                    for name, a in acc_by_blur.items()},
            "mean_iou_tp_above_high": {VISDRONE_NAME[c]: round(v, 4) for c in sorted(ap_by_class)
                                       if (v := acc.mean_iou_above(c, HIGH)) is not None},
            "net_ms_median": round(float(np.median(net_ms[3:] or net_ms)), 2), "frames": len(net_ms),
            "at_high_thresh": at_high,
            "recall_by_size": {VISDRONE_NAME[c]: {label: {
                "objects": by_size[(c, b, "high", "gt")],
                "recall_above_high": round(by_size[(c, b, "high", "tp")] / max(by_size[(c, b, "high", "gt")], 1), 4),
                "recall_above_low": round(by_size[(c, b, "low", "tp")] / max(by_size[(c, b, "low", "gt")], 1), 4)}
                for b, label in enumerate(size_bin_labels()) if by_size[(c, b, "high", "gt")]}
                for c in sorted({c for c, *_ in by_size})}}


def named(ap_by_class: dict[int, float]) -> dict[str, float]:
    """Class id -> AP as class name -> AP to 4 decimals, in class-id order (the JSON's form)."""
    return {VISDRONE_NAME[c]: round(v, 4) for c, v in sorted(ap_by_class.items())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", required=True)
    ap.add_argument("--preset", default="uav")
    ap.add_argument("--num-seqs", type=int, default=10)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--input-size", default=None, help="override WIDTHxHEIGHT")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/detection_ap"))
    args = ap.parse_args()
    frames = list(load_frames(args.preset, args.seed, args.num_seqs, args.frames))
    hw = parse_input_size(args.input_size) if args.input_size else None
    rows = [evaluate(m, frames, args.threads, hw) for m in args.model]
    result = {"date": dt.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "command": "python " + " ".join(sys.argv), "preset": args.preset, "seed": args.seed,
              "num_seqs": args.num_seqs, "frames_per_seq": args.frames,
              "distinct_objects": distinct_objects(frames), "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_path(args.out, ".json").write_text(json.dumps(result, indent=2) + "\n")
    classes = sorted({c for r in rows for c in r["ap50"]})
    lines = [f"Detection AP50 on {args.num_seqs} x {args.frames} frames of `--preset {args.preset}` "
             f"(seed {args.seed}); {result['date']}, {result['machine']}", "",
             f"`{result['command']}`", "",
             "| model | input | " + " | ".join(classes) + " | vehicles mean | net ms (median) |",
             "|---" * (len(classes) + 4) + "|"]
    label = model_labels([r["model"] for r in rows])
    for r in rows:
        lines.append(f"| {label[r['model']]} | {r['input_hw'][0]}x{r['input_hw'][1]} | "
                     + " | ".join(f"{r['ap50'].get(c, float('nan')):.3f}" for c in classes)
                     + f" | {r['ap50_vehicles_mean']:.3f} | {r['net_ms_median']:.1f} |")
    for r in rows:
        lines.append(f"| {label[r['model']]}, objects >= {VISIBLE:.0%} visible | | "
                     + " | ".join(f"{r['ap50_visible'].get(c, float('nan')):.3f}" for c in classes)
                     + f" | {r['ap50_visible_vehicles_mean']:.3f} | |")
    for key, what in (("ap75", "AP75"), ("mean_iou_tp_above_high", f"mean IoU of the AP50 hits above {HIGH}"),
                      (f"ap50_objects_min_{MIN_SIZE_PX:g}px", f"objects >= {MIN_SIZE_PX:g} px (COCO's size-range rule)")):
        for r in rows:
            lines.append(f"| {label[r['model']]}, {what} | | "
                         + " | ".join(f"{r[key].get(c, float('nan')):.3f}" for c in classes) + " | | |")
    for r in rows:
        for name, v in r["ap50_by_motion_blur"].items():
            if v["frames"]:
                lines.append(f"| {label[r['model']]}, {name} frames ({v['frames']}) | | "
                             + " | ".join(f"{v['ap50'].get(c, float('nan')):.3f}" for c in classes) + " | | |")
    lines.append("| distinct objects | | " + " | ".join(str(result["distinct_objects"].get(c, 0)) for c in classes)
                 + " | | |")
    lines += ["", f"Detections above {HIGH} (what the tracker starts and matches tracks with): recall, "
              "false positives by cause, and missed objects by cause", "",
              "(\"of which also own\": the other-class false positives whose object was also found as its "
              "own class, i.e. a second peak of the wrong class. A miss counts under the first cause that "
              f"applies: a box of its class with IoU >= 0.5 scored at most {HIGH}; another class's box above "
              f"{HIGH} with IoU >= 0.5; its class's box above {HIGH} with IoU >= 0.1, not matched to it; no box. "
              "\"score below, another class higher\": the \"score below\" misses on which another class's box "
              "with IoU >= 0.5 scored higher than the best of its own class)", "",
              "| model | class | objects | recall | FP: " + " | FP: ".join(FP_CAUSES) + " | of which also own | missed: "
              + " | missed: ".join(MISS_CAUSES) + f" | {CLASS_DOUBT} |",
              "|---" * (6 + len(FP_CAUSES) + len(MISS_CAUSES)) + "|"]
    for r in rows:
        for name, v in r["at_high_thresh"].items():
            lines.append(f"| {label[r['model']]} | {name} | {v['gt']} | {v['recall']:.3f} | "
                         + " | ".join(str(v[k]) for k in FP_CAUSES) + f" | {v['other class, also own']} | "
                         + " | ".join(str(v["missed"][k]) for k in MISS_CAUSES)
                         + f" | {v[CLASS_DOUBT]} |")
    bins = size_bin_labels()
    lines += ["", f"Recall by object size: sqrt(w h) in network-input px (one cell = 4 px); per bin, "
              f"objects / recall above {HIGH} / recall above {LOW} (the AP's ceiling)", "",
              "| model | class | " + " | ".join(f"{b} px" for b in bins) + " |", "|---" * (len(bins) + 2) + "|"]
    for r in rows:
        for name, per_bin in r["recall_by_size"].items():
            cells = [f"{v['objects']} / {v['recall_above_high']:.3f} / {v['recall_above_low']:.3f}"
                     if (v := per_bin.get(b)) else "" for b in bins]
            lines.append(f"| {label[r['model']]} | {name} | " + " | ".join(cells) + " |")
    report_path(args.out, ".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
