"""The AMOT association engine in NumPy: Kalman, AMC costs, dense responses, MTC, tracker."""
from __future__ import annotations

from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.tracker import TrackedObjects, Tracker

__all__ = ["TrackedObjects", "Tracker", "TrackerConfig"]
