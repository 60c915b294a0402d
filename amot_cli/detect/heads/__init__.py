"""Head families of contract 2 (SPEC "Contract 2"), chosen by the ``amot.head`` metadata key.

Each family module has ``needed_outputs(meta, graph_outputs)`` (the outputs it reads, ``id``
aside; AmotError when the graph lacks one) and ``decode(outputs, meta, letterbox, image_hw,
min_score, top_k, class_mask) -> (Detections, ReidFrame | None)``. ``centernet`` is contract 1
(and a file without ``amot.head``); ``gfl`` is NanoDet/GFL; ``yolo`` is ultralytics / YOLOX.
"""
from __future__ import annotations

from types import ModuleType

from amot_cli.detect.heads import centernet, gfl, yolo
from amot_cli.detect.model_meta import ModelMeta

FAMILIES: dict[str, ModuleType] = {"centernet": centernet, "gfl": gfl, "yolo": yolo}


def family(meta: ModelMeta) -> ModuleType:
    """The decoder module of ``meta.head``."""
    return FAMILIES[meta.head]
