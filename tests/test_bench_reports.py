"""benchmarks/speed.py's report: two model files of one name (the bundled file and an older
one under runs/) are told apart by their paths in both tables, on a recorded payload (a copy of
``benchmarks/results/stage11_float_boxes/speed_ab/speed.json``, kept as a fixture)."""
from __future__ import annotations

import json
from pathlib import Path

from benchmarks import speed

RECORDED = Path(__file__).resolve().parent / "fixtures" / "speed_same_name_models.json"


def test_same_named_models_are_labelled_by_path() -> None:
    payload = json.loads(RECORDED.read_text())
    assert {r["model"] for r in payload["rows"]} == {"amot-synth-s-int8.onnx"}   # one file name, two files
    text = speed.render(payload)
    for path in ("runs/whf/old/amot-synth-s-int8.onnx", "models/amot-synth-s-int8.onnx"):
        rows = [line for line in text.splitlines() if line.startswith(f"| {path} |")]
        assert len(rows) == 4   # two end-to-end rows (video off / on) and two target rows
    # a payload written before model_path existed still renders, by file name
    for r in payload["rows"]:
        del r["model_path"]
    assert "| amot-synth-s-int8.onnx | 672x384 |" in speed.render(payload)


def test_report_path_keeps_dots_inside_the_stem() -> None:
    from benchmarks.report import report_path

    assert report_path(Path("r/iou_0.5"), ".md") == Path("r/iou_0.5.md")
    assert report_path(Path("r/iou_0.7"), ".json") == Path("r/iou_0.7.json")
    assert report_path(Path("r/reid.json"), ".md") == Path("r/reid.md")
    assert report_path(Path("r/reid.md"), ".json") == Path("r/reid.json")
    assert report_path("detection_ap", ".json") == Path("detection_ap.json")
