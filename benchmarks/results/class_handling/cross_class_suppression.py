"""Record of a trial (2026-12-24, not adopted): ``benchmarks/detection_ap.py`` with a
cross-class suppression after the CenterNet decode. Among vehicle detections (car, van, truck,
bus), greedily by score, a box of another class with IoU > ``XCLS_IOU`` with a kept box is
dropped (0: off, the decoder as bundled). Pedestrians are untouched.

    XCLS_IOU=0.7 python benchmarks/results/class_handling/cross_class_suppression.py \
        --model models/amot-synth-s-int8.onnx --preset hard --num-seqs 10 --frames 40 --seed 3000 \
        --out benchmarks/results/class_handling/det_hard3000_x07
"""
from __future__ import annotations

import os
import runpy
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO))
from amot_cli.detect.onnx_model import OnnxDetector  # noqa: E402
from amot_cli.detections import Detections  # noqa: E402
from amot_cli.metrics.detection import iou_xyxy  # noqa: E402

VEHICLES = (4, 5, 6, 9)
THRESHOLD = float(os.environ.get("XCLS_IOU", "0"))
_decode = OnnxDetector.decode


def decode(self, outputs, lb, image_hw):
    dets, frame = _decode(self, outputs, lb, image_hw)
    if THRESHOLD <= 0 or len(dets.scores) < 2:
        return dets, frame
    rows = np.flatnonzero(np.isin(dets.classes, VEHICLES))
    rows = rows[np.argsort(-dets.scores[rows], kind="stable")]
    iou = iou_xyxy(dets.boxes_xyxy[rows], dets.boxes_xyxy[rows])
    cls = dets.classes[rows]
    alive = np.ones(len(rows), bool)
    for i in range(len(rows)):
        if alive[i]:
            alive &= ~((iou[i] > THRESHOLD) & (cls != cls[i]) & (np.arange(len(rows)) > i))
    keep = np.ones(len(dets.scores), bool)
    keep[rows[~alive]] = False
    return Detections(dets.boxes_xyxy[keep], dets.scores[keep], dets.classes[keep],
                      dets.embeddings[keep]), frame


OnnxDetector.decode = decode
runpy.run_path(str(REPO / "benchmarks" / "detection_ap.py"), run_name="__main__")
