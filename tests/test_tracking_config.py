"""TrackerConfig: defaults, presets, YAML loading and one-line errors naming the key."""
from __future__ import annotations

import pytest

from amot_cli.errors import AmotError
from amot_cli.tracking import TrackerConfig


def test_defaults_are_the_papers_and_releases():
    c = TrackerConfig.preset("amot")
    assert (c.high_thresh, c.new_track_thresh, c.low_thresh) == (0.4, 0.4, 0.2)
    assert (c.stage1_thresh, c.stage2_thresh, c.stage3_thresh) == (0.6, 0.8, 0.2)
    assert (c.unconfirmed_thresh, c.duplicate_thresh, c.track_buffer) == (0.5, 0.15, 30)
    assert (c.sigma, c.mtc_lambda_px, c.mtc_overlap_iou) == (5.0, 3.0, 0.2)
    assert (c.mtc_min_history, c.mtc_consecutive, c.ema_alpha) == (10, 3, 0.9)
    assert c.amc and c.mtc and c.amc_direction == "both" and c.cost_form == 1
    assert not c.motion_gate
    # per-class low thresholds keyed by VisDrone id: truck 6 / bus 9 > 0.1, van 5 disabled
    assert c.low_thresh_for(6) == 0.1 and c.low_thresh_for(9) == 0.1
    assert c.low_thresh_for(5) is None and c.low_thresh_for(4) == 0.2
    assert c.max_time_lost(30) == 30 and c.max_time_lost(60) == 60


def test_baseline_preset_and_overrides():
    b = TrackerConfig.preset("baseline")
    assert not b.amc and not b.mtc and b.motion_gate
    assert b.stage1_thresh == 0.6
    f = TrackerConfig.preset("amot", amc_direction="forward")
    assert f.amc_direction == "forward" and f.mtc
    with pytest.raises(AmotError, match="unknown tracker preset"):
        TrackerConfig.preset("deepsort")


def test_fairmot_preset_is_the_baseline_with_fairmots_rules():
    b, f = TrackerConfig.preset("baseline"), TrackerConfig.preset("fairmot")
    assert b.byte_low_stage and b.stage2_lost and b.per_class and not b.iou_plus_one
    assert b.output_box == TrackerConfig.preset("amot").output_box == "detection"
    diff = {k: v for k, v in f.to_dict().items() if b.to_dict()[k] != v}
    assert diff == {"stage1_thresh": 0.4, "stage2_thresh": 0.5, "unconfirmed_thresh": 0.7,
                    "byte_low_stage": False, "stage2_lost": False, "iou_plus_one": True,
                    "output_box": "kalman"}


def test_yaml_preset_plus_overrides_and_round_trip(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("preset: baseline\nmtc: true\nsigma: 7\nlow_thresh_by_class: {6: 0.15, 5: null}\n")
    c = TrackerConfig.from_yaml(p)
    assert not c.amc and c.mtc and c.sigma == 7.0 and isinstance(c.sigma, float)
    assert c.low_thresh_by_class == {6: 0.15, 5: None}
    assert TrackerConfig.from_dict(c.to_dict()) == c
    empty = tmp_path / "e.yaml"
    empty.write_text("")
    assert TrackerConfig.from_yaml(empty) == TrackerConfig()


@pytest.mark.parametrize("data, key", [
    ({"sigmaa": 5}, "sigmaa"),
    ({"sigma": "five"}, "sigma"),
    ({"sigma": -1}, "sigma"),
    ({"amc": 1}, "amc"),
    ({"track_buffer": 2.5}, "track_buffer"),
    ({"track_buffer": 0}, "track_buffer"),
    ({"high_thresh": 1.5}, "high_thresh"),
    ({"cost_form": 4}, "cost_form"),
    ({"amc_direction": "sideways"}, "amc_direction"),
    ({"output_box": "centre"}, "output_box"),
    ({"low_thresh_by_class": {"car": 0.1}}, "low_thresh_by_class"),
    ({"low_thresh_by_class": {6: 2.0}}, "low_thresh_by_class"),
    ({"preset": "nope"}, "preset"),
])
def test_bad_keys_and_values_raise_one_line_errors(data, key):
    with pytest.raises(AmotError) as exc:
        TrackerConfig.from_dict(data)
    msg = str(exc.value)
    assert "\n" not in msg and (key in msg or "preset" in msg)


def test_bad_yaml_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("sigma: [1,\n")
    with pytest.raises(AmotError, match="not valid YAML"):
        TrackerConfig.from_yaml(p)
    with pytest.raises(AmotError, match="cannot read"):
        TrackerConfig.from_yaml(tmp_path / "missing.yaml")
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n")
    with pytest.raises(AmotError, match="mapping"):
        TrackerConfig.from_yaml(lst)
