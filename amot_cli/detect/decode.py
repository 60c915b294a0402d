"""Compatibility name: the CenterNet decode now lives in :mod:`amot_cli.detect.heads.centernet`."""
from __future__ import annotations

from amot_cli.detect.heads.centernet import decode as decode_heads
from amot_cli.detect.heads.centernet import peak_nms
from amot_cli.detect.heads.common import normalise_columns

__all__ = ["decode_heads", "normalise_columns", "peak_nms"]
