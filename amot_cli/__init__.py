"""amot: real-time multi-object tracking for drone video (AMOT: AMC + MTC) on a CPU.

The runtime never imports torch: ONNX models run through onnxruntime and all association
is NumPy.
"""
from __future__ import annotations

__version__ = "0.1.0"
