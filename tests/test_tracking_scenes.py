"""Behaviour on synthetic scenes (ground truth + synthetic embeddings and ReID maps)."""
from __future__ import annotations

import numpy as np
import pytest

from amot_cli.detections import Detections
from amot_cli.tracking import Tracker, TrackerConfig
from amot_cli.tracking.track import TrackState
from tracking_scenes import (SceneOptions, assign_gt, build_scene, id_switches, linear_gt, run,
                             track_ids_per_gt)

GRID = [(100.0 + 100 * i, 100.0 + 100 * j) for i in range(4) for j in range(3)]


def _amot(**kw) -> Tracker:
    return Tracker(TrackerConfig.preset("amot", **kw))


def _baseline(**kw) -> Tracker:
    return Tracker(TrackerConfig.preset("baseline", **kw))


def test_a_camera_jump_amot_keeps_ids_baseline_loses_them():
    gt = linear_gt(GRID, [(1.0, 0.5)] * len(GRID), 20, jumps={11: (60.0, 0.0)})
    scene = build_scene(gt)
    # the output is the matched detection's box (the released AMOT code), so the jump frame
    # counts at IoU 0.5 too; a Kalman-corrected box would lag ~20 px behind the 60-px jump
    amot = assign_gt(scene, run(_amot(), scene))
    base = assign_gt(scene, run(_baseline(), scene))
    lagging = assign_gt(scene, run(_amot(output_box="kalman"), scene))
    assert len(lagging[10]) < len(GRID) // 2
    # every object, every frame from 2 on (frame 1 starts the tracks), one id throughout
    assert all(len(m) == len(GRID) for m in amot[1:])
    assert all(len(ids) == 1 for ids in track_ids_per_gt(amot).values())
    assert id_switches(amot) == 0
    # the baseline's Kalman gate rejects every 60-px pair: the objects get new ids
    assert sum(len(ids) > 1 for ids in track_ids_per_gt(base).values()) >= 9
    assert len(base[10]) == 0   # nothing output on the jump frame (all unconfirmed / lost)


def _missing_scene(extra_missing=()):
    gt = linear_gt([(100.0, 100.0), (300.0, 200.0)], [(2.0, 1.0), (1.0, 0.0)], 25)
    return gt, build_scene(gt, SceneOptions(missing={(15, 1), (16, 1), *extra_missing}))


def test_b_mtc_continues_through_two_missed_detections():
    gt, scene = _missing_scene()
    out = run(_amot(), scene)
    tid = int(out[13].ids[0])                       # object 1's track at frame 14
    for f in (15, 16):
        o = out[f - 1]
        k = np.flatnonzero(o.ids == tid)
        assert len(k) == 1 and o.is_continued[k[0]]
        c = (o.boxes_xyxy[k[0], :2] + o.boxes_xyxy[k[0], 2:]) / 2
        x, y, w, h = gt[f - 1].boxes_xywh[0]
        assert np.hypot(c[0] - (x + w / 2), c[1] - (y + h / 2)) < 3.0
    assert tid in out[16].ids and not out[16].is_continued[list(out[16].ids).index(tid)]
    base = run(_baseline(), scene)
    btid = int(base[13].ids[0])
    assert btid not in base[14].ids and btid not in base[15].ids
    assert all(not o.is_continued.any() for o in base)


def test_c_lookalike_pair_crossing_keeps_identities():
    gt = linear_gt([(100.0, 150.0), (250.0, 160.0)], [(3.0, 0.0), (-3.0, 0.0)], 45)
    scene = build_scene(gt, SceneOptions(lookalikes=[(1, 2)], lookalike_cos=0.95))
    per = assign_gt(scene, run(_amot(), scene))
    assert id_switches(per) == 0
    ids = track_ids_per_gt(per)
    assert len(ids[1]) == 1 and len(ids[2]) == 1 and ids[1] != ids[2]


@pytest.mark.parametrize("fps, gap, same", [(30, 32, True), (30, 33, False),
                                            (60, 62, True), (60, 63, False)])
def test_d_lost_track_expires_after_buffer(fps, gap, same):
    # FairMOT/ByteTrack expire after association and keep an expired track in the Lost pool
    # one more frame: last updated on frame f, still matched on f + max_time_lost + 2
    last, back = 10, 10 + gap            # object 1 last seen at `last`, back at `back`
    gt = linear_gt([(200.0, 200.0), (400.0, 100.0)], [(0.0, 0.0), (1.0, 0.0)], back + 3)
    hidden = {(f, 1) for f in range(last + 1, back)}
    scene = build_scene(gt, SceneOptions(hidden=hidden))
    tracker = Tracker(TrackerConfig.preset("amot"), frame_rate=fps)
    assert tracker.max_time_lost == fps        # 30-frame buffer at 30 fps, scaled by fps/30
    per = assign_gt(scene, run(tracker, scene))
    before, after = per[last - 1][1], per[back + 1][1]
    assert (before == after) is same


def test_e_ids_unique_across_classes():
    gt = linear_gt([(200.0, 200.0), (208.0, 200.0), (400.0, 300.0)], [(1.0, 1.0)] * 3, 15,
                   classes=[4, 5, 1])
    scene = build_scene(gt)
    tracker = _amot()
    out = run(tracker, scene)
    for o in out[1:]:
        assert len(o) == 3 and len(set(o.ids.tolist())) == 3
        assert sorted(o.classes.tolist()) == [1, 4, 5]
    per_class = {c: {int(i) for o in out for i, k in zip(o.ids, o.classes) if k == c}
                 for c in (1, 4, 5)}
    assert all(len(v) == 1 for v in per_class.values())
    assert len(set.union(*per_class.values())) == 3
    other = _amot()                      # the id counter belongs to the instance
    assert sorted(run(other, scene[:2])[1].ids.tolist()) == [1, 2, 3]


def test_f_empty_frames_no_tracks_no_dets_and_no_reid():
    gt = linear_gt([(200.0, 200.0), (300.0, 100.0)], [(1.0, 0.0)] * 2, 12)
    scene = build_scene(gt)
    t = _amot()
    for o in (t.update(Detections.empty(64), None), t.update(Detections.empty(64), scene[0].reid)):
        assert len(o) == 0 and o.boxes_xyxy.shape == (0, 4) and o.ids.dtype == np.int64
    outs = [t.update(s.dets, None) for s in scene[:5]]          # non-AMC path
    assert [len(o) for o in outs] == [0, 2, 2, 2, 2]
    outs += [t.update(s.dets, s.reid) for s in scene[5:8]]      # AMC path picks up
    assert len({tuple(sorted(o.ids.tolist())) for o in outs[1:]}) == 1
    o = t.update(Detections.empty(), scene[8].reid)               # 0 dets, map present
    assert o.boxes_xyxy.shape[1] == 4 and np.isfinite(o.boxes_xyxy).all()
    for _ in range(40):
        o = t.update(Detections.empty(), None)
    assert len(o) == 0 and not t.tracks
    t.reset()
    assert t.frame_id == 0      # frame 1 after reset: tracks confirmed at once, ids from 1
    assert sorted(t.update(scene[0].dets, scene[0].reid).ids.tolist()) == [1, 2]


def test_g_mtc_candidate_overlapping_a_detection_becomes_lost():
    gt, scene = _missing_scene()
    # frame 15: a van (class 5) detection where car 1 is -> IoU >= 0.2 vetoes MTC
    s = scene[14]
    x, y, w, h = gt[14].boxes_xywh[0]
    extra = Detections(np.array([[x, y, x + w, y + h]], np.float32), np.array([0.8], np.float32),
                       np.array([5], np.int32), s.dets.embeddings[:1].copy())
    s.dets = Detections(*(np.concatenate([a, b]) for a, b in zip(
        (s.dets.boxes_xyxy, s.dets.scores, s.dets.classes, s.dets.embeddings),
        (extra.boxes_xyxy, extra.scores, extra.classes, extra.embeddings))))
    t = _amot()
    out = run(t, scene[:15])
    tid = int(out[13].ids[0])
    assert tid not in out[14].ids
    assert next(tr for tr in t.tracks if tr.track_id == tid).state == TrackState.Lost


def test_mtc_track_leaving_the_image_is_removed():
    gt = linear_gt([(562.0, 200.0), (300.0, 100.0)], [(4.0, 0.0), (1.0, 0.0)], 30)
    scene = build_scene(gt)     # object 1's centre leaves the 640-px image at frame 21
    with_hw, without = _amot(), _amot()
    run(with_hw, scene, image_hw=(384, 640))
    run(without, scene)
    assert {tr.track_id for tr in with_hw.tracks} == {2}
    assert {tr.track_id: tr.state for tr in without.tracks}[1] == TrackState.Lost


@pytest.mark.parametrize("preset", ["amot", "baseline"])
def test_output_box_is_the_matched_detection_unless_kalman_is_asked(preset):
    gt = linear_gt([(100.0, 100.0), (300.0, 200.0)], [(2.0, 1.0), (1.0, 0.0)], 25)
    scene = build_scene(gt, SceneOptions(box_noise_px=0.5, missing={(15, 1), (16, 1)}))
    det_t, kal_t = (Tracker(TrackerConfig.preset(preset, output_box=m)) for m in ("detection", "kalman"))
    continued = 0
    for k, s in enumerate(scene):
        d, kf = det_t.update(s.dets, s.reid), kal_t.update(s.dets, s.reid)
        assert d.ids.tolist() == kf.ids.tolist()      # the box choice changes no decision
        for i, tid in enumerate(d.ids.tolist()):
            if d.is_continued[i]:                      # MTC (amot, frames 15-16): Kalman box
                np.testing.assert_allclose(d.boxes_xyxy[i], kf.boxes_xyxy[i])
                continued += 1
                continue
            # the box of this frame's detection of the same object, to float32 precision
            diff = np.abs(s.dets.boxes_xyxy - d.boxes_xyxy[i]).max(axis=1)
            assert diff.min() < 1e-4
            track = next(t for t in kal_t.tracks if t.track_id == tid)
            np.testing.assert_allclose(kf.boxes_xyxy[i], track.box_xyxy, atol=1e-3)
            if k >= 2:                                # Kalman-corrected: not the raw detection
                assert np.abs(s.dets.boxes_xyxy - kf.boxes_xyxy[i]).max(axis=1).min() > 1e-2
    assert continued == (2 if preset == "amot" else 0)


def _stage1_log(tracker: Tracker) -> dict[int, list]:
    log: dict[int, list] = {}
    tracker.stage1_observer = lambda r: log.setdefault(r.frame_id, []).append(r)
    return log


def test_stage1_observer_reports_the_cost_terms_hand_checked():
    # two objects 200 px apart, 1 px/frame right; frame 2: every term by hand
    gt = linear_gt([(100.0, 100.0), (300.0, 100.0)], [(1.0, 0.0)] * 2, 2)
    scene = build_scene(gt, SceneOptions(box_noise_px=0.0))
    tracker = _amot()
    log = _stage1_log(tracker)
    run(tracker, scene)
    (rec,) = log[2]
    assert rec.track_ids.tolist() == [1, 2] and rec.track_states.tolist() == [TrackState.Tracked] * 2
    e1, e2 = scene[0].dets.embeddings, scene[1].dets.embeddings
    np.testing.assert_allclose(rec.c_app, np.maximum(0, 1 - e1 @ e2.T), atol=1e-6)
    # frame 1's boxes (zero velocity after initiation) vs frame 2's: 30x30 boxes 1 px apart
    assert rec.c_iou[0, 0] == pytest.approx(1 - 29 * 30 / (2 * 900 - 29 * 30))
    assert rec.c_iou[0, 1] == 1.0
    # both peaks land on the object's own cell (+ the true sub-cell offset): on the centres
    np.testing.assert_allclose(np.diag(rec.d_forward_px), 0.0, atol=1e-4)
    np.testing.assert_allclose(np.diag(rec.d_backward_px), 0.0, atol=1e-4)
    assert rec.d_forward_px[0, 1] == pytest.approx(200.0, abs=1e-3)
    c_amc = 1 - np.exp(-(rec.d_forward_px + rec.d_backward_px.T) / (2 * 5.0 ** 2))
    np.testing.assert_allclose(rec.c_amc, c_amc)
    np.testing.assert_allclose(rec.cost, 1 - (1 - c_amc * rec.c_iou) * (1 - rec.c_app))


def test_hidden_object_that_jumps_is_not_re_found_form_1_veto():
    # object 1 is hidden on frames 5-6 (no detection, not in the map) while the camera jumps
    # 80 px on frame 7: its Lost track's forward peak finds it and the appearance agrees, but
    # the backward peak (over frame 6's map, where it is hidden) lands far away; with no IoU
    # left, form 1 gives C_uni ~ 1 whatever C_App says -- the paper's method, documented in
    # benchmarks/id_switches.py (the "vetoed: Lost" column)
    gt = linear_gt([(100.0, 100.0), (300.0, 250.0)], [(1.0, 0.0)] * 2, 8, jumps={7: (80.0, 0.0)})
    scene = build_scene(gt, SceneOptions(hidden={(5, 1), (6, 1)}))
    tracker = _amot()
    log = _stage1_log(tracker)
    outputs = run(tracker, scene)
    rec = next(r for r in log[7] if 1 in r.track_ids)
    i, j = int(np.flatnonzero(rec.track_ids == 1)[0]), 0      # det 0 of frame 7 is object 1
    assert rec.track_states[i] == TrackState.Lost
    assert rec.c_app[i, j] < 0.05 and rec.c_iou[i, j] == 1.0
    assert rec.d_forward_px[i, j] < 2.0 and rec.d_backward_px[j, i] > 100.0
    assert rec.cost[i, j] > 0.99
    assert 1 not in outputs[-1].ids.tolist() and 2 in outputs[-1].ids.tolist()
