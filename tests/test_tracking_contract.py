"""Every preset / ablation variant: same input -> well-formed output (synth ground truth)."""
from __future__ import annotations

import numpy as np
import pytest

from amot_cli.tracking import Tracker, TrackerConfig
from tracking_scenes import (SceneOptions, assign_gt, build_scene, id_switches, linear_gt, run,
                             synth_gt)

VARIANTS = {
    "amot": {},
    "baseline": {"preset": "baseline"},
    "forward-only": {"amc_direction": "forward"},
    "backward-only": {"amc_direction": "backward"},
    "form-2": {"cost_form": 2},
    "form-3": {"cost_form": 3},
    "mtc-off": {"mtc": False},
    "amc-off": {"amc": False},
    "gated": {"motion_gate": True},
}


@pytest.fixture(scope="module")
def scene():
    try:
        gt = synth_gt(seed=1, num_frames=40, size_wh=(1280, 720))
        size = (1280, 720)
    except ImportError:      # amot_cli.synth not installed: hand-made traffic instead
        starts = [(80.0 + 90 * i, 100.0 + 120 * (i % 4)) for i in range(12)]
        gt = linear_gt(starts, [(2.0 * (-1) ** i, 0.5) for i in range(12)], 40,
                       classes=[4, 4, 5, 6, 9, 1] * 2)
        size = (1280, 720)
    rng = np.random.default_rng(5)
    missing = {(g.frame, int(i)) for g in gt for i in g.ids if rng.random() < 0.08}
    scores = {(g.frame, int(i)): float(rng.uniform(0.25, 0.95)) for g in gt for i in g.ids}
    return build_scene(gt, SceneOptions(dim=32, size_wh=size, missing=missing, scores=scores))


@pytest.mark.parametrize("name, with_reid", [(n, True) for n in VARIANTS] + [("amot", False)])
def test_outputs_well_formed(scene, name, with_reid):
    tracker = Tracker(TrackerConfig.from_dict(VARIANTS[name]))
    outs = run(tracker, scene, with_reid=with_reid, image_hw=(720, 1280))
    seen_classes = set()
    for s, o in zip(scene, outs):
        seen_classes |= set(s.dets.classes.tolist())
        n = len(o)
        assert o.ids.shape == (n,) and o.boxes_xyxy.shape == (n, 4)
        assert o.scores.shape == (n,) and o.classes.shape == (n,) and o.is_continued.shape == (n,)
        assert len(set(o.ids.tolist())) == n and (o.ids >= 1).all()
        assert np.isfinite(o.boxes_xyxy).all()
        assert (o.boxes_xyxy[:, 2] > o.boxes_xyxy[:, 0]).all()
        assert ((o.scores >= 0) & (o.scores <= 1)).all()
        assert set(o.classes.tolist()) <= seen_classes
        fresh = ~o.is_continued
        assert set(o.classes[fresh].tolist()) <= set(s.dets.classes.tolist())
        if not with_reid or not tracker.config.mtc:
            assert not o.is_continued.any()
    assert sum(len(o) for o in outs) > 0


def test_amot_not_worse_than_baseline_on_synth(scene):
    amot = assign_gt(scene, run(Tracker(TrackerConfig.preset("amot")), scene))
    base = assign_gt(scene, run(Tracker(TrackerConfig.preset("baseline")), scene))
    assert id_switches(amot) <= id_switches(base)
    assert sum(map(len, amot)) >= sum(map(len, base))
