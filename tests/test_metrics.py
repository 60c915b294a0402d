"""Metrics: hand-computed cases, VisDrone rules, and equality with TrackEval's golden numbers.

``tests/fixtures/metrics/golden.json`` was produced by TrackEval 1.3.0 itself
(``tests/fixtures/metrics/make_golden.py``); TrackEval is not needed to run these tests.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from amot_cli.errors import AmotError, InputFormatError
from amot_cli.io.mot_text import MotTable
from amot_cli.metrics import clear, evaluate, evaluate_tables
from amot_cli.metrics.preprocess import inside_ignored
from amot_cli.metrics.seqdata import box_iou, build_seq_data
from benchmarks.id_switches import classify

FIXTURES = Path(__file__).parent / "fixtures" / "metrics"
GOLDEN = json.loads((FIXTURES / "golden.json").read_text())


def _assert_same(ours: dict, golden: dict, where: str) -> None:
    for key, value in golden.items():
        assert key in ours, f"{where}: {key} missing"
        if isinstance(value, (list, int)) and not isinstance(value, bool):
            assert ours[key] == value, f"{where}: {key} {ours[key]} != {value}"
        else:
            assert ours[key] == pytest.approx(value, abs=1e-9), f"{where}: {key}"


def test_golden_tud_mot() -> None:
    report = evaluate(FIXTURES / "mot", FIXTURES / "mot_pred")
    assert report.fmt == "mot" and set(report.sequences) == {"TUD-Campus", "TUD-Stadtmitte"}
    for seq, golden in GOLDEN["mot"]["sequences"].items():
        _assert_same(report.sequences[seq]["all"], golden, seq)
    _assert_same(report.overall, GOLDEN["mot"]["combined"], "COMBINED")
    campus = report.sequences["TUD-Campus"]["all"]
    assert round(100 * campus["MOTA"], 2) == 52.65 and round(100 * campus["IDF1"], 2) == 55.77


def test_golden_visdrone_per_class_and_combined() -> None:
    report = evaluate(FIXTURES / "visdrone", FIXTURES / "visdrone_pred")  # auto-detected
    assert report.fmt == "visdrone"
    for seq, rows in GOLDEN["visdrone"]["sequences"].items():
        for row, golden in rows.items():
            _assert_same(report.sequences[seq][row], golden, f"{seq}/{row}")
    for row, golden in GOLDEN["visdrone"]["combined"].items():
        _assert_same(report.combined[row], golden, f"COMBINED/{row}")


def _tracks(frames: list[int], ids: list[int], boxes: list[list[float]],
            classes: list[int] | None = None, scores: list[float] | None = None) -> MotTable:
    n = len(frames)
    return MotTable(frames=np.array(frames, np.int32), ids=np.array(ids, np.int32),
                    boxes_xywh=np.array(boxes, np.float64).reshape(n, 4),
                    scores=np.array(scores or [1.0] * n, np.float32),
                    classes=np.array(classes or [1] * n, np.int32),
                    visibility=np.full(n, -1.0, np.float32))


def _two_objects(n_frames: int = 6) -> MotTable:
    frames, ids, boxes = [], [], []
    for f in range(1, n_frames + 1):
        for k, x in ((1, 0.0), (2, 100.0)):
            frames.append(f)
            ids.append(k)
            boxes.append([x + 2 * f, 10.0, 20.0, 40.0])
    return _tracks(frames, ids, boxes)


def test_perfect_tracking() -> None:
    gt = _two_objects()
    m = evaluate_tables({"s": (gt, gt, None)}).overall
    assert m["MOTA"] == 1.0 and m["IDF1"] == 1.0 and m["HOTA"] == pytest.approx(1.0)
    assert (m["CLR_FP"], m["CLR_FN"], m["IDSW"], m["Frag"], m["MT"], m["ML"]) == (0, 0, 0, 0, 2, 0)
    assert m["MOTP"] == pytest.approx(1.0) and m["LocA"] == pytest.approx(1.0)


def test_one_id_switch() -> None:
    gt = _two_objects()
    pred = gt.select(np.arange(len(gt)))
    pred.ids = np.where((pred.ids == 1) & (pred.frames >= 4), 9, pred.ids).astype(np.int32)
    m = evaluate_tables({"s": (gt, pred, None)}).overall
    assert m["IDSW"] == 1 and m["CLR_TP"] == 12
    assert m["MOTA"] == pytest.approx((12 - 0 - 1) / 12)
    # identity: object 1 best matched to id 1 for 3 of 6 frames -> 3 IDFN and 3 IDFP
    assert (m["IDTP"], m["IDFN"], m["IDFP"]) == (9, 3, 3)


def test_id_switch_events_and_their_causes() -> None:
    """Object 1 (gt id 1): frames 1-3 id 1, frame 4 id 2 (the track of object 2 jumps onto it:
    a swap by an existing track), missed on frame 5, frame 6 a fresh id 7 (not re-found).
    Object 2 (gt id 2): frames 1-3 id 2, frame 4 nothing (its track left), frames 5-6 id 2
    again (no switch: the same id)."""
    gt = _two_objects()
    frames, ids, boxes = [], [], []
    for f, x1, x2 in ((1, 1, 2), (2, 1, 2), (3, 1, 2), (4, 2, None), (5, None, 2), (6, 7, 2)):
        for k, tid in ((1, x1), (2, x2)):
            if tid is not None:
                frames.append(f)
                ids.append(tid)
                boxes.append([(0.0 if k == 1 else 100.0) + 2 * f, 10.0, 20.0, 40.0])
    pred = _tracks(frames, ids, boxes)
    data = build_seq_data(gt, pred, 6)
    events: list = []
    res = clear.eval_sequence(data, switches=events)
    assert res["IDSW"] == 2 == len(events)
    # (0-based frame, gt, previous tracker id, new tracker id, frames since last matched);
    # contiguous tracker ids: 1 -> 0, 2 -> 1, 7 -> 2
    assert [(t, b, a, gap) for t, _g, b, a, gap in events] == [(3, 0, 1, 0), (5, 1, 2, 1)]
    assert classify(data) == {"swap": 1, "not re-found: new track": 1}
    # a camera jump into 0-based timestep 4 lies between object 1's last match (timestep 3) and
    # its switch (5); the swap at 3 was before it. A jump into 3 is the swap's own move.
    for jump_at, after_jump in ((4, 1), (5, 1), (3, 1), (2, 0)):
        shifts = np.full(6, 3.0)
        shifts[jump_at] = 60.0
        assert classify(data, shifts)["after a camera jump"] == after_jump, jump_at


def test_fragmentation_and_misses() -> None:
    gt = _two_objects()
    pred = gt.select(~((gt.ids == 2) & np.isin(gt.frames, [3, 4])))
    m = evaluate_tables({"s": (gt, pred, None)}).overall
    assert (m["CLR_FN"], m["Frag"], m["IDSW"]) == (2, 1, 0)


def test_empty_predictions() -> None:
    gt = _two_objects()
    m = evaluate_tables({"s": (gt, MotTable.empty(), 6)}).overall
    assert (m["CLR_FN"], m["ML"], m["IDFN"], m["MOTA"], m["HOTA"]) == (12, 2, 12, 0.0, 0.0)


def test_gt_flag_zero_is_dropped_in_mot() -> None:
    gt = _two_objects()
    gt.scores = np.where(gt.ids == 2, 0.0, 1.0).astype(np.float32)
    m = evaluate_tables({"s": (gt, gt.select(gt.ids == 1), None)}).overall
    assert (m["CLR_TP"], m["CLR_FP"], m["CLR_FN"]) == (6, 0, 0)


def test_iou_matches_hand_computation() -> None:
    iou = box_iou(np.array([[0, 0, 10, 10]]), np.array([[5, 0, 10, 10], [20, 20, 1, 1],
                                                        [0, 0, 0, 5]]))
    np.testing.assert_allclose(iou, [[50 / 150, 0.0, 0.0]])


def test_visdrone_ignored_region_rule() -> None:
    region = _tracks([1], [0], [[0, 0, 100, 100]], classes=[0], scores=[0.0])
    boxes = _tracks([1, 1, 1, 2], [1, 2, 3, 4],
                    [[50, 0, 100, 10], [51, 0, 100, 10], [10, 10, 5, 5], [10, 10, 5, 5]])
    # 50 % inside -> dropped; 49 % inside -> kept; other frames are unaffected
    assert inside_ignored(boxes, region).tolist() == [True, False, True, False]


def test_visdrone_drops_ignored_boxes_from_both_sides_and_matches_per_class() -> None:
    gt = MotTable.concat([
        _tracks([1, 2], [0, 0], [[0, 0, 100, 100]] * 2, classes=[0, 0], scores=[0.0, 0.0]),
        _tracks([1, 2], [1, 1], [[10, 10, 20, 20]] * 2, classes=[4, 4]),       # inside: dropped
        _tracks([1, 2], [2, 2], [[200, 10, 20, 20]] * 2, classes=[4, 4]),
        _tracks([1, 2], [3, 3], [[300, 10, 20, 20]] * 2, classes=[1, 1]),
    ])
    pred = MotTable.concat([
        _tracks([1, 2], [7, 7], [[10, 10, 20, 20]] * 2, classes=[4, 4]),       # inside: dropped
        _tracks([1, 2], [8, 8], [[200, 10, 20, 20]] * 2, classes=[4, 4]),
        _tracks([1, 2], [9, 9], [[300, 10, 20, 20]] * 2, classes=[4, 4]),      # wrong class
    ])
    report = evaluate_tables({"s": (gt, pred, None)}, fmt="visdrone")
    car, ped = report.combined["car"], report.combined["pedestrian"]
    assert (car["CLR_TP"], car["CLR_FP"], car["CLR_FN"]) == (2, 2, 0)
    assert (ped["CLR_TP"], ped["CLR_FP"], ped["CLR_FN"]) == (0, 0, 2)
    assert report.overall["CLR_FP"] == 2 and report.overall["CLR_FN"] == 2


def test_duplicate_id_in_frame_is_an_error() -> None:
    gt = _two_objects()
    pred = _tracks([1, 1], [5, 5], [[0, 0, 5, 5], [10, 10, 5, 5]])
    with pytest.raises(InputFormatError, match="frame 1 has id 5 more than once"):
        evaluate_tables({"s": (gt, pred, None)})


def test_gt_without_evaluable_rows_is_an_error() -> None:
    gt = _two_objects()
    gt.scores[:] = 0
    with pytest.raises(AmotError, match="no evaluable rows"):
        evaluate_tables({"s": (gt, gt, None)})
    with pytest.raises(AmotError, match="ground truth is empty"):
        evaluate_tables({"s": (MotTable.empty(), gt, None)})


def test_a_sequence_without_evaluable_gt_counts_its_predictions_as_false_positives() -> None:
    """TrackEval evaluates such a sequence (every prediction a false positive) rather than
    stopping the benchmark; only when no sequence has evaluable ground truth is it an error."""
    gt = _two_objects()
    silent = _two_objects()
    silent.scores[:] = 0  # all rows flagged not to evaluate
    stray = _tracks([1, 2, 3], [7, 7, 7], [[0, 0, 5, 5]] * 3)
    report = evaluate_tables({"a": (gt, gt, None), "b": (silent, stray, None)})
    assert (report.sequences["b"]["all"]["CLR_FP"], report.sequences["b"]["all"]["CLR_TP"]) == (3, 0)
    overall = report.overall
    assert (overall["CLR_TP"], overall["CLR_FP"], overall["CLR_FN"]) == (12, 3, 0)
    assert list(overall["HOTA_FP"]) == [3] * 19 and overall["IDFP"] == 3  # at each of the 19 alphas
    assert len(report.warnings) == 1 and "b gt: ground truth has no evaluable rows" in report.warnings[0]
    assert "count as false positives" in report.warnings[0]


def test_golden_mot17_preprocessing() -> None:
    report = evaluate(FIXTURES / "mot17", FIXTURES / "mot_pred" / "TUD-Stadtmitte.txt",
                      fmt="mot17")
    assert report.classes == ("pedestrian",)
    _assert_same(report.overall, GOLDEN["mot17"]["sequences"]["TUD-Stadtmitte"], "mot17")


def test_outcomes_at_threshold_hand_checked() -> None:
    from benchmarks.detection_ap import outcomes_at_threshold

    car, van = 4, 5
    gt = np.array([[0, 0, 40, 20], [100, 0, 140, 20], [200, 0, 240, 20]], float)
    gt_cls, difficult = np.array([car, car, van]), np.array([False, False, True])
    dets = np.array([
        [0, 0, 40, 20],        # car on car 0: tp
        [1, 0, 41, 20],        # car on car 0 again: duplicate
        [0, 0, 40, 20],        # van on car 0: other class (car 0 is also found as a car)
        [100, 0, 120, 20],     # car, IoU 0.5 with car 1 -> tp (>= 0.5)
        [300, 0, 340, 20],     # car on nothing: background
        [200, 0, 240, 20],     # van on the difficult van: neither tp nor fp
        [110, 0, 150, 20],     # car, IoU 0.6 with car 1 (already found) -> duplicate
        [125, 0, 165, 20],     # van, IoU 0.23 with car 1 only: partial box
        [0, 0, 40, 20],        # car below the score threshold: ignored
        [200, 0, 240, 20],     # car on the (difficult) van: other class; the van is also found as a van
    ], float)
    scores = np.array([0.9, 0.8, 0.7, 0.95, 0.6, 0.9, 0.5, 0.45, 0.3, 0.42])
    cls = np.array([car, car, van, car, car, van, car, van, car, car])
    out = outcomes_at_threshold(dets, scores, cls, gt, gt_cls, difficult, min_score=0.4)
    assert dict(out) == {(car, "gt"): 2, (car, "tp"): 2, (car, "duplicate"): 2, (car, "background"): 1,
                         (van, "other class"): 1, (van, "partial box"): 1, (van, "other class, also own"): 1,
                         (car, "other class"): 1, (car, "other class, also own"): 1}
    # the same van peak on car 0 when no car detection is above the threshold: not "also own"
    # (then car 0 is missed as called a van, and car 1 has no box at all)
    out = outcomes_at_threshold(dets[2:3], scores[2:3], cls[2:3], gt, gt_cls, difficult, min_score=0.4)
    assert dict(out) == {(car, "gt"): 2, (van, "other class"): 1, (car, "miss: other class"): 1,
                         (car, "miss: no box"): 1}
    # each miss under the first cause that applies
    gt4 = np.array([[0, 0, 40, 20], [100, 0, 140, 20], [200, 0, 240, 20], [300, 0, 340, 20]], float)
    dets4 = np.array([
        [0, 0, 40, 20],        # car on car A at 0.3: A missed, "score below"
        [0, 0, 40, 20],        # a van on car A at 0.8 too: "score below" comes first
        [100, 0, 140, 20],     # van on car B at 0.8: B missed, "other class"
        [220, 0, 260, 20],     # car at 0.9 with IoU 0.33 on car C: C missed, "misplaced box"
    ], float)                  # nothing near car D: "no box"
    out = outcomes_at_threshold(dets4, [0.3, 0.8, 0.8, 0.9], [car, van, van, car], gt4, [car] * 4, [False] * 4,
                                min_score=0.4)
    assert dict(out) == {(car, "gt"): 4, (van, "other class"): 2, (car, "partial box"): 1,
                         (car, "miss: score below"): 1, (car, "score below, another class higher"): 1,
                         (car, "miss: other class"): 1, (car, "miss: misplaced box"): 1, (car, "miss: no box"): 1}
    # a van box on car A that scores under the car box (0.2 < 0.3): the miss is not in class doubt
    out = outcomes_at_threshold(dets4[:2], [0.3, 0.2], [car, van], gt4[:1], [car], [False], min_score=0.4)
    assert dict(out) == {(car, "gt"): 1, (car, "miss: score below"): 1}


def test_ap75_and_the_mean_iou_of_the_hits_hand_checked() -> None:
    from amot_cli.metrics.detection import APAccumulator

    car = 4
    gt = np.array([[0, 0, 40, 20], [100, 0, 140, 20]], float)
    dets = np.array([
        [0, 0, 40, 20],        # 0.9: car A, IoU 1.0
        [100, 0, 128, 20],     # 0.8: car B, IoU 28/40 = 0.7: a hit at 0.5, not at 0.75
        [300, 0, 340, 20],     # 0.6: background
        [0, 0, 36, 20],        # 0.3: IoU 0.9 with car A, already taken: a false positive
    ], float)
    scores, cls = np.array([0.9, 0.8, 0.6, 0.3]), np.array([car] * 4)
    ap50, ap75 = APAccumulator(), APAccumulator(iou_threshold=0.75)
    for acc in (ap50, ap75):
        acc.add(dets, scores, cls, gt, np.array([car, car]), np.zeros(2, bool))
    # AP50: hits at ranks 1 and 2 -> recall 1 at precision 1; AP75: one hit at rank 1 -> 0.5
    assert ap50.result() == {car: pytest.approx(1.0)}
    assert ap75.result() == {car: pytest.approx(0.5)}
    assert ap50.mean_iou_above(car, 0.4) == pytest.approx((1.0 + 0.7) / 2)
    assert ap50.mean_iou_above(car, 0.85) == pytest.approx(1.0)
    assert ap50.mean_iou_above(car, 0.95) is None
    assert ap75.mean_iou_above(car, 0.0) == pytest.approx(1.0)


def test_ap_over_a_size_range_ignores_what_is_outside_it_hand_checked() -> None:
    """COCO's size-range rule: objects outside the range are difficult, and an unmatched
    detection outside it counts neither way; a matched one still takes its object."""
    from amot_cli.metrics.detection import APAccumulator

    ped = 1
    gt = np.array([[0, 0, 10, 20], [100, 0, 104, 8]], float)      # A: large, B: small (left out)
    dets = np.array([
        [300, 0, 303, 6],      # 0.9: background, small -> ignored (a false positive without the rule)
        [100, 0, 104, 8],      # 0.8: on the small object B -> ignored (its object is difficult)
        [400, 0, 410, 20],     # 0.7: background, large -> a false positive
        [0, 0, 10, 20],        # 0.6: object A -> a hit
    ], float)
    scores, cls = np.array([0.9, 0.8, 0.7, 0.6]), np.array([ped] * 4)
    small_det = np.array([True, True, False, False])
    plain, ranged = APAccumulator(), APAccumulator()
    plain.add(dets, scores, cls, gt, [ped, ped], [False, False])
    ranged.add(dets, scores, cls, gt, [ped, ped], [False, True], det_ignored=small_det)
    # plain: hits at ranks 2 and 4 of 2 objects -> 0.5 x 1/2 + 0.5 x 2/4 = 0.5
    assert plain.result() == {ped: pytest.approx(0.5)}
    # ranged: one counted object, found at rank 2 of the counted detections -> precision 1/2
    assert ranged.result() == {ped: pytest.approx(0.5)}
    assert ranged.counts_above(ped, 0.0) == (1, 1, 1)
    # without the large background box the range's AP is 1 (the small boxes do not count)
    ranged = APAccumulator()
    keep = [0, 1, 3]
    ranged.add(dets[keep], scores[keep], cls[keep], gt, [ped, ped], [False, True], det_ignored=small_det[keep])
    assert ranged.result() == {ped: pytest.approx(1.0)}
    assert ranged.counts_above(ped, 0.0) == (1, 0, 1)
    # an image without objects: its small boxes are ignored, its large ones false positives
    empty = APAccumulator()
    empty.add(dets[:3], scores[:3], cls[:3], np.zeros((0, 4)), [], [], det_ignored=small_det[:3])
    assert empty.counts_above(ped, 0.0) == (0, 1, 0)


def test_input_side_px_is_sqrt_wh_times_the_letterbox_ratio() -> None:
    from benchmarks.detection_ap import input_side_px

    boxes = np.array([[0, 0, 8, 32], [10, 10, 10, 30], [5, 5, 1, 1]], float)   # 16 x 0.5; 0 wide; inverted
    assert input_side_px(boxes, 0.5).tolist() == [8.0, 0.0, 0.0]


def test_recall_by_size_bins_hand_checked() -> None:
    from benchmarks.detection_ap import SIZE_EDGES_PX, size_bin_counts, size_bin_labels, size_bins

    assert SIZE_EDGES_PX[:4] == (4.0, 6.0, 7.0, 8.0)
    labels = size_bin_labels()
    assert labels[0] == "< 4" and labels[1] == "4-6" and labels[-1] == ">= 48" and len(labels) == len(SIZE_EDGES_PX) + 1
    # sqrt(w h) in input px = image px x ratio 0.5: 8 x 8 -> 4 (bin "4-6": an edge goes up),
    # 6 x 24 -> 6 ("6-7"), 2 x 8 -> 2 ("< 4"), 200 x 50 -> 50 (">= 48")
    gt = np.array([[0, 0, 8, 8], [100, 0, 106, 24], [200, 0, 202, 8], [300, 0, 500, 50]], float)
    bins = size_bins(gt, 0.5)
    assert bins.tolist() == [1, 2, 0, len(SIZE_EDGES_PX)]
    ped, car = 1, 4
    # objects 0 and 1 pedestrians, 2 a pedestrian too hidden (difficult), 3 a car
    dets = np.array([[0, 0, 8, 8], [100, 0, 106, 24], [200, 0, 202, 8], [300, 0, 500, 50]], float)
    out = size_bin_counts(dets, [0.9, 0.2, 0.9, 0.03], [ped, ped, ped, car], gt, [ped, ped, ped, car],
                          [False, False, True, False], bins)
    # object 0 found above both thresholds; object 1 only above 0.05; the car's box (0.03) is
    # below both; the difficult object's bin is not counted
    assert dict(out) == {(ped, 1, "high", "gt"): 1, (ped, 1, "high", "tp"): 1,
                         (ped, 1, "low", "gt"): 1, (ped, 1, "low", "tp"): 1,
                         (ped, 2, "high", "gt"): 1, (ped, 2, "low", "gt"): 1, (ped, 2, "low", "tp"): 1,
                         (car, len(SIZE_EDGES_PX), "high", "gt"): 1, (car, len(SIZE_EDGES_PX), "low", "gt"): 1}


def test_inside_regions_is_the_tracking_evaluations_ignore_rule() -> None:
    from amot_cli.metrics.preprocess import boxes_inside_regions as inside_regions

    region = np.array([[0, 0, 10, 10]], float)
    boxes = np.array([[5, 0, 10, 10],     # half inside: 0.5 >= 0.5 -> ignored
                      [6, 0, 10, 10],     # 40 % inside -> kept
                      [2, 2, 4, 4],       # wholly inside -> ignored
                      [20, 20, 5, 5]], float)  # outside -> kept
    np.testing.assert_array_equal(inside_regions(boxes, region), [True, False, True, False])
    assert inside_regions(boxes, np.zeros((0, 4))).tolist() == [False] * 4
    # the same rule for a detection AP: detections come as xyxy, ground truth as xywh
    from amot_cli.metrics.preprocess import kept_outside_regions

    det_xyxy = np.c_[boxes[:, :2], boxes[:, :2] + boxes[:, 2:]]
    det_keep, gt_keep = kept_outside_regions(det_xyxy, boxes, region)
    assert det_keep.tolist() == gt_keep.tolist() == [False, True, False, True]
    assert kept_outside_regions(np.zeros((0, 4)), boxes, np.zeros((0, 4)))[1].tolist() == [True] * 4
