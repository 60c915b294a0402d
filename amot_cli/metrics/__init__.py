"""Tracking metrics identical to TrackEval's: HOTA, CLEAR (MOTA ...) and Identity (IDF1 ...).

Public API::

    evaluate(gt_path, pred_path, fmt=None) -> EvalReport
    evaluate_tables({seq: (gt_table, pred_table, num_frames)}, fmt="mot") -> EvalReport
    format_table(report) -> str
"""
from __future__ import annotations

from amot_cli.metrics.evaluate import EvalReport, evaluate, evaluate_tables
from amot_cli.metrics.table import format_table

__all__ = ["EvalReport", "evaluate", "evaluate_tables", "format_table"]
