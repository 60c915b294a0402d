"""amot: real-time multi-object tracking for drone video (AMOT: AMC + MTC) on a CPU.

The runtime never imports torch: ONNX models run through onnxruntime and all association
is NumPy. The Python API (the same code the ``amot`` command runs)::

    from amot_cli import Detector, Tracker, TrackerConfig, Detections

    detector = Detector()                       # bundled model; or a path, or a name ("synth")
    tracker = Tracker(TrackerConfig())          # the paper's thresholds
    dets, reid = detector.detect(frame_bgr)     # (H, W, 3) uint8 BGR frame
    tracks = tracker.update(dets, reid)         # ids, boxes_xyxy, scores, classes

Names are imported on first use, so ``import amot_cli`` stays light.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "Detector": "amot_cli.detect.onnx_model",
    "resolve_model": "amot_cli.detect.onnx_model",
    "Detections": "amot_cli.detections",
    "ReidFrame": "amot_cli.detections",
    "Tracker": "amot_cli.tracking.tracker",
    "TrackedObjects": "amot_cli.tracking.tracker",
    "TrackerConfig": "amot_cli.tracking.config",
    "AmotError": "amot_cli.errors",
}
__all__ = sorted(_EXPORTS) + ["__version__"]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs (``X as X`` marks a re-export)
    from amot_cli.detect.onnx_model import Detector as Detector, resolve_model as resolve_model
    from amot_cli.detections import Detections as Detections, ReidFrame as ReidFrame
    from amot_cli.errors import AmotError as AmotError
    from amot_cli.tracking.config import TrackerConfig as TrackerConfig
    from amot_cli.tracking.tracker import TrackedObjects as TrackedObjects, Tracker as Tracker


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'amot_cli' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
