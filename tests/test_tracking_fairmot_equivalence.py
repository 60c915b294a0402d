"""The baseline preset, switched to FairMOT's rules, against a literal FairMOT loop: same IDs.

``TrackerConfig.preset("fairmot")`` is ``preset("baseline")`` with every deliberate
difference from FairMOT's ``JDETracker.update`` switched to FairMOT's rule (config
docstring). tests/fairmot_reference.py re-implements that loop independently; both see the
same detections + embeddings of ``amot synth`` ground truth with box noise, embedding noise,
dropped detections, low scores, look-alikes and clutter, and must output the same track IDs
with the same Kalman boxes on every frame. The reference's event counts show the scene
drives every bookkeeping path (re-activation, Lost expiry, unconfirmed removal, duplicates
where a Tracked track is dropped for a Lost one).
"""
from __future__ import annotations

import numpy as np
import pytest

from amot_cli.tracking import Tracker, TrackerConfig
from fairmot_reference import run_reference
from tracking_scenes import SceneOptions, build_scene, synth_gt


def _scene(seed: int, preset: str, num_frames: int):
    gt = synth_gt(seed=seed, num_frames=num_frames, size_wh=(1280, 720), preset=preset)
    rng = np.random.default_rng(seed)
    ids = sorted({int(i) for g in gt for i in g.ids})
    missing = {(g.frame, int(i)) for g in gt for i in g.ids if rng.random() < 0.12}
    scores = {(g.frame, int(i)): float(rng.uniform(0.3, 0.95)) for g in gt for i in g.ids}
    twins = [(a, b) for a, b in zip(ids[0::7], ids[1::7])]
    opt = SceneOptions(dim=32, size_wh=(1280, 720), box_noise_px=1.5, emb_noise=0.12,
                       lookalikes=twins, lookalike_cos=0.9, missing=missing, scores=scores,
                       clutter_per_frame=2.0, seed=seed)
    return build_scene(gt, opt)


def _ours(scene, per_class: bool) -> list[dict[int, np.ndarray]]:
    tracker = Tracker(TrackerConfig.preset("fairmot", per_class=per_class), frame_rate=30.0)
    out = []
    for s in scene:
        o = tracker.update(s.dets, s.reid, (720, 1280))
        out.append({int(i): b.astype(np.float64) for i, b in zip(o.ids, o.boxes_xyxy)})
    return out


BOOKKEEPING = ("reactivated", "iou_matched", "expired", "unconfirmed_removed",
               "duplicate_tracked_dropped")
# FairMOT's list order keeps an expired track one more frame in the Lost pool; re-found
# there, it is dropped the next time it is lost (Tracker._expire)
LIST_QUIRKS = ("refound_after_expiry", "lost_again_dropped")


# seeds whose scenes drive every event in the reference (renderer version 5 moved `hard`'s: 14 -> 23;
# version 6 `uav`'s: 11 -> 13, where 11 no longer drops a duplicate Tracked track; version 7 back
# to 11, where 13 no longer does)
@pytest.mark.parametrize("seed, preset, per_class, frames, events", [
    (11, "uav", False, 120, BOOKKEEPING), (23, "hard", True, 60, BOOKKEEPING + LIST_QUIRKS)])
def test_fairmot_preset_gives_fairmots_ids_frame_by_frame(seed, preset, per_class, frames,
                                                          events):
    scene = _scene(seed, preset, frames)
    ref, counts = run_reference(((s.dets.boxes_xyxy, s.dets.scores, s.dets.classes,
                                  s.dets.embeddings) for s in scene), per_class=per_class)
    ours = _ours(scene, per_class)
    for frame, (a, b) in enumerate(zip(ours, ref), start=1):
        assert sorted(a) == sorted(b), f"frame {frame}: ids differ"
        for tid in a:
            np.testing.assert_allclose(a[tid], b[tid], atol=2e-3, err_msg=f"frame {frame} id {tid}")
    assert sum(map(len, ours)) > 8 * len(scene)
    for event in events:             # the scene drove every bookkeeping path
        assert counts[event] > 0, event


def test_the_switches_are_what_makes_the_baseline_differ():
    """The plain baseline (BYTE low stage, Lost tracks in stage 2, the paper's thresholds)
    is not FairMOT: on the same scene its IDs differ from the reference's."""
    scene = _scene(11, "uav", 60)
    ref, _ = run_reference(((s.dets.boxes_xyxy, s.dets.scores, s.dets.classes,
                             s.dets.embeddings) for s in scene), per_class=True)
    tracker = Tracker(TrackerConfig.preset("baseline"))
    base = [set(tracker.update(s.dets, s.reid).ids.tolist()) for s in scene]
    assert any(a != set(b) for a, b in zip(base, ref))
