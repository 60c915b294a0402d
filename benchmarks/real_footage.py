"""Real footage: every bundled model on OpenCV's ``vtest.avi`` against hand-checked boxes.

    python benchmarks/real_footage.py                     # every bundled model, AMOT + baseline
    python benchmarks/real_footage.py --peers-python /tmp/peers-venv/bin/python   # + peers

Per model, one detector pass over frames 1..300 (10 fps, 768x576) feeds, in lockstep, AMOT
(the paper's defaults), the ``baseline`` preset, AMOT with C_uni form 2, AMOT with FairMOT's
Kalman gate on stage 1 (``amot_gate``; the paper drops it), AMOT without AMC and without the
gate (``amc_off_no_gate``: appearance alone plus MTC, what AMC has to rescue), and the peers'
``.npz`` (``peers_run.py``, same detections and embeddings). Scored on the 30 annotated frames
(1, 11, ..., 291) of ``tests/fixtures/real/vtest`` (``benchmarks/real_data.py``):

- detection: person AP50 (VOC all-point; mostly hidden people, flag 0, are "difficult"),
  precision and recall of the detections above the tracker's ``high_thresh`` (0.4, the
  threshold that starts and matches tracks);
- tracking of pedestrians: HOTA, IDF1, MOTA, IDs with TrackEval's MOT17 rules on the annotated
  frames (flag-0 people are distractors: predictions on them are removed, not counted).

Writes ``results/real_footage.json|.md``. This is real footage, not the synthetic benchmark;
30 frames of one static-camera scene, so differences of a few points are within noise.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.detections import Detections, ReidFrame  # noqa: E402
from amot_cli.io.mot_text import MotTable, read_mot  # noqa: E402
from amot_cli.metrics import evaluate_tables  # noqa: E402
from amot_cli.metrics.detection import APAccumulator, iou_xyxy  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from benchmarks import common, real_data  # noqa: E402
from benchmarks.peers_export import NpzSink  # noqa: E402

PEDESTRIAN = 1
MOT17_DISTRACTOR = 8
BUNDLED = ("amot-coco-nanodet-int8.onnx", "amot-synth-s-int8.onnx")
PEERS = ("bytetrack", "ocsort", "botsort")


def xyxy(table: MotTable) -> np.ndarray:
    b = np.asarray(table.boxes_xywh, np.float64)
    return np.c_[b[:, :2], b[:, :2] + b[:, 2:]]


class DetectionSink:
    """Person AP50 and precision/recall at ``threshold`` on the annotated frames."""

    def __init__(self, gt: MotTable, threshold: float) -> None:
        self.gt = gt.select(gt.classes == PEDESTRIAN)
        self.frames = set(real_data.annotated_frames(gt))
        self.threshold = threshold
        self.ap = APAccumulator()
        self.tp = self.fp = self.fn = 0

    def begin(self, seq: common.BenchSeq) -> None:
        pass

    def frame(self, number: int, dets: Detections, reid: ReidFrame, image_hw: tuple[int, int]) -> None:
        if number not in self.frames:
            return
        g = self.gt.select(self.gt.frames == number)
        boxes, difficult = xyxy(g), g.scores == 0
        persons = dets.classes == PEDESTRIAN
        self.ap.add(dets.boxes_xyxy[persons], dets.scores[persons], dets.classes[persons], boxes,
                    np.full(len(g), PEDESTRIAN), difficult)
        keep = persons & (dets.scores > self.threshold)
        d = dets.boxes_xyxy[keep][np.argsort(-dets.scores[keep], kind="stable")]
        taken = np.zeros(len(g), bool)
        iou = iou_xyxy(d, boxes) if len(g) else np.zeros((len(d), 0))
        for k in range(len(d)):  # greedy by score, as the AP matcher
            cand = np.where(taken, -1.0, iou[k]) if len(g) else np.zeros(0)
            j = int(np.argmax(cand)) if len(cand) else -1
            if j >= 0 and cand[j] >= 0.5:
                taken[j] = True
                self.tp += int(not difficult[j])
            else:
                self.fp += 1
        self.fn += int((~taken & ~difficult).sum())

    def end(self, seq: common.BenchSeq) -> None:
        pass

    def result(self) -> dict[str, Any]:
        return {"person_AP50": round(self.ap.result().get(PEDESTRIAN, float("nan")), 4),
                "threshold": self.threshold, "TP": self.tp, "FP": self.fp, "FN": self.fn,
                "precision": round(self.tp / max(self.tp + self.fp, 1), 4),
                "recall": round(self.tp / max(self.tp + self.fn, 1), 4)}


def pedestrian_gt(gt: MotTable) -> MotTable:
    """Pedestrian rows for the MOT17 rules: flag-0 (mostly hidden) people become distractors."""
    g = gt.select(gt.classes == PEDESTRIAN)
    hidden = g.scores == 0
    g.classes[hidden] = MOT17_DISTRACTOR
    g.scores[hidden] = 1.0
    return g


def score_tracks(gt: MotTable, pred: MotTable) -> dict[str, Any]:
    frames = np.asarray(real_data.annotated_frames(gt))
    pred = pred.select(np.isin(pred.frames, frames) & (pred.classes == PEDESTRIAN))
    report = evaluate_tables({"vtest": (pedestrian_gt(gt), pred, real_data.FRAMES)}, fmt="mot17")
    m = report.combined["pedestrian"]   # the one class of the MOT17 rules
    return {k: m[k] for k in ("HOTA", "DetA", "AssA", "MOTA", "IDF1", "IDSW", "CLR_FP", "CLR_FN") if k in m}


def run_peers(python: str, npz_dir: Path, out_dir: Path) -> dict[str, MotTable]:
    subprocess.run([python, str(common.REPO / "benchmarks" / "peers_run.py"), "--npz-dir", str(npz_dir),
                    "--out-dir", str(out_dir), "--strides", "1"], check=True)
    return {p: read_mot(out_dir / p / "s1" / "vtest.txt") for p in PEERS
            if (out_dir / p / "s1" / "vtest.txt").is_file()}


def bench_model(model: Path, clip: Path, gt: MotTable, args: argparse.Namespace) -> dict[str, Any]:
    detector = OnnxDetector(model, threads=args.threads)
    specs = [common.TrackerSpec("amot", TrackerConfig()),
             common.TrackerSpec("baseline", TrackerConfig.preset("baseline")),
             common.TrackerSpec("amot_form2", TrackerConfig(cost_form=2)),
             common.TrackerSpec("amot_gate", TrackerConfig(motion_gate=True)),
             common.TrackerSpec("amc_off_no_gate", TrackerConfig(amc=False))]
    seq = common.BenchSeq("real", "vtest", clip, gt, real_data.FRAMES, real_data.FPS)
    det_sink = DetectionSink(gt, TrackerConfig().high_thresh)
    with tempfile.TemporaryDirectory(prefix="amot-real-") as tmp:
        sinks = [det_sink, NpzSink(Path(tmp) / "npz")]
        runs, stats = common.run_lockstep([seq], detector, specs, sinks)
        tracking = {name: {**score_tracks(gt, run.tables["vtest"]),
                           "tracker_ms_per_frame": round(run.ms_per_frame, 2)}
                    for name, run in runs.items()}
        if args.peers_python:
            for name, table in run_peers(args.peers_python, Path(tmp) / "npz", Path(tmp) / "peers").items():
                tracking[name] = score_tracks(gt, table)
    return {"model": common.model_info(detector), "detection": det_sink.result(), "tracking": tracking,
            "detector_ms_per_frame": round(1000 * stats.seconds / max(stats.frames, 1), 1)}


def render(results: dict[str, dict[str, Any]]) -> str:
    det_rows = [[name, r["detection"]["person_AP50"], r["detection"]["precision"], r["detection"]["recall"],
                 r["detection"]["FP"], r["detection"]["FN"], r["detector_ms_per_frame"]]
                for name, r in results.items()]
    lines = ["### Person detection on the annotated frames", "",
             common.markdown_table(["model", "AP50", "precision @0.4", "recall @0.4", "FP", "FN",
                                    "detector ms/frame"], det_rows), ""]
    for name, r in results.items():
        rows = [[t, *[common.fmt_cell(m.get(k), k) for k in ("HOTA", "AssA", "IDF1", "MOTA", "IDSW")]]
                for t, m in r["tracking"].items()]
        lines += [f"### Pedestrian tracking with `{name}` (same detections for every row)", "",
                  common.markdown_table(["tracker", "HOTA", "AssA", "IDF1", "MOTA", "IDs"], rows), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", help="ONNX model (repeatable; default: every bundled one)")
    ap.add_argument("--clip", default=None, help="vtest.avi (default: found or fetched with apt)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--peers-python", default=None, help="python of the peers venv (requirements-peers.txt)")
    ap.add_argument("--out", default=str(common.RESULTS_DIR))
    common.add_blas_arg(ap)
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    clip = Path(args.clip) if args.clip else real_data.fetch_vtest()
    gt = real_data.load_fixture()
    models = [Path(m) for m in args.model] if args.model else [common.REPO / "models" / m for m in BUNDLED]
    labels = common.model_labels(models)
    results = {labels[str(m)]: bench_model(m, clip, gt, args) for m in models}
    payload = {"benchmark": "real_footage", "command": common.command_line(), "machine": common.machine_info(),
               "clip": str(clip), "fixture": str(real_data.FIXTURE.relative_to(common.REPO)),
               "annotated_frames": real_data.annotated_frames(gt), "results": results}
    title = "Real footage: OpenCV's vtest.avi, 30 hand-checked frames (not synthetic)"
    md = "\n".join(common.header_lines(title, payload)) + "\n" + render(results)
    common.write_results(args.out, "real_footage", payload, md)


if __name__ == "__main__":
    main()
