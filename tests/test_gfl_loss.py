"""GFL losses (export/gfl_loss.py) on tiny tensors, against values computed by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from export.gfl_loss import (GflLoss, aligned_iou_giou, atss_assign, distribution_focal_loss,  # noqa: E402
                             expected_distance, priors, quality_focal_loss)

LN2, LN3 = math.log(2), math.log(3)


def test_quality_focal_loss_by_hand() -> None:
    logits = torch.tensor([[0.0, LN3]])            # sigmoid 0.5, 0.75
    label, score = torch.tensor([1]), torch.tensor([0.5])
    neg = LN2 * 0.5 ** 2                            # class 0: BCE(0.5 -> 0) * 0.5^2
    pos = -(0.5 * math.log(0.75) + 0.5 * math.log(0.25)) * (0.75 - 0.5) ** 2   # class 1, IoU target 0.5
    assert float(quality_focal_loss(logits, label, score)) == pytest.approx(neg + pos, abs=1e-6)
    assert float(quality_focal_loss(logits, label, score, torch.tensor([[0.0, 1.0]]))) == pytest.approx(pos, abs=1e-6)
    # a negative prior: every class is pushed to 0
    assert float(quality_focal_loss(logits, torch.tensor([-1]), score)) == pytest.approx(
        neg + math.log(4) * 0.75 ** 2, abs=1e-6)


def test_distribution_focal_loss_and_expectation_by_hand() -> None:
    logits = torch.log(torch.tensor([[1.0, 2.0, 1.0]]))        # softmax 0.25, 0.5, 0.25
    got = distribution_focal_loss(logits, torch.tensor([0.25]))
    assert float(got) == pytest.approx(0.75 * math.log(4) + 0.25 * math.log(2), abs=1e-6)
    assert float(expected_distance(logits)) == pytest.approx(1.0, abs=1e-6)


def test_giou_by_hand() -> None:
    a = torch.tensor([[0.0, 0, 2, 2], [0, 0, 2, 2]])
    b = torch.tensor([[1.0, 1, 3, 3], [0, 0, 2, 2]])
    iou, giou = aligned_iou_giou(a, b)
    # overlap 1, union 7, enclosing box 9
    np.testing.assert_allclose(iou.numpy(), [1 / 7, 1.0], atol=1e-6)
    np.testing.assert_allclose(giou.numpy(), [1 / 7 - 2 / 9, 1.0], atol=1e-6)


def test_priors_follow_the_runtime_order() -> None:
    c, s, lv = priors((32, 48), (8, 16))
    assert len(c) == 4 * 6 + 2 * 3
    np.testing.assert_allclose(c[:2].numpy(), [[4, 4], [12, 4]])
    np.testing.assert_allclose(c[24].numpy(), [8, 8])
    assert s[23] == 8 and s[24] == 16 and lv.tolist() == [0] * 24 + [1] * 6


def test_atss_threshold_is_mean_plus_std_of_the_candidates() -> None:
    # one level, stride 8, 4x4 priors at 4, 12, 20, 28; anchors 8x8 (scale 1); box (0,0)-(12,12).
    # nearest 4 priors: (4,4) (12,4) (4,12) (12,12); anchor IoUs 64/144, 32/176, 32/176, 16/192
    c, s, lv = priors((32, 32), (8,))
    ious = np.array([64 / 144, 32 / 176, 32 / 176, 16 / 192])
    thr = ious.mean() + ious.std(ddof=1)        # 0.2229 + 0.1549 = 0.3777: only (4,4) passes
    assert ious[0] >= thr > ious[1]
    got = atss_assign(c, s, lv, torch.tensor([[0.0, 0, 12, 12]]), topk=4, anchor_scale=1.0)
    assert got.tolist() == [0] + [-1] * 15


def test_atss_ambiguity_and_centre_inside() -> None:
    # topk 1: every box's single candidate is its nearest prior (threshold = its own IoU).
    # B (3,3)-(11,9) and A (0,0)-(10,10) both pick prior (4,4): anchor IoU 25/87 vs 64/100 -> A.
    # C (6,0)-(11,7): nearest prior (12,4) lies outside it -> no positive.
    c, s, lv = priors((32, 32), (8,))
    gt = torch.tensor([[3.0, 3, 11, 9], [0, 0, 10, 10], [6, 0, 11, 7]])
    got = atss_assign(c, s, lv, gt, topk=1, anchor_scale=1.0)
    assert got.tolist() == [1] + [-1] * 15
    assert atss_assign(c, s, lv, gt[:0], topk=1).tolist() == [-1] * 16


def _targets(boxes_cells: list[list[float]], classes: list[int], ignore_left: bool = False,
             valid: tuple[float, float] = (1.0, 1.0)) -> dict:
    k = 4
    mask, cls, box = torch.zeros(1, k), torch.full((1, k), -1), torch.zeros(1, k, 4)
    for i, (b, c) in enumerate(zip(boxes_cells, classes)):
        mask[0, i], cls[0, i], box[0, i] = 1, c, torch.tensor(b)
    ign = torch.zeros(1, 8, 8)          # 32x32 px at stride 4
    if ignore_left:
        ign[0, :, :4] = 1
    return {"mask": mask, "cls": cls, "box_cells": box, "ignore": ign, "hm_valid": torch.tensor([valid])}


def test_gfl_loss_negatives_respect_ignored_regions_and_unannotated_classes() -> None:
    loss = GflLoss((8, 16), reg_max=2)
    out = {"cls_logits": torch.zeros(1, 20, 2), "reg": torch.zeros(1, 20, 12)}
    each = 0.25 * LN2                                   # BCE(0.5 -> 0) * 0.5^2 per prior and class
    assert loss(out, _targets([], []))[1]["qfl"] == pytest.approx(20 * 2 * each, abs=1e-5)
    # left half ignored: 8 of 16 stride-8 priors and 2 of 4 stride-16 priors stay
    assert loss(out, _targets([], [], ignore_left=True))[1]["qfl"] == pytest.approx(10 * 2 * each, abs=1e-5)
    assert loss(out, _targets([], [], valid=(1.0, 0.0)))[1]["qfl"] == pytest.approx(20 * each, abs=1e-5)


def test_gfl_loss_is_lower_for_the_right_box_and_class() -> None:
    loss = GflLoss((8,), reg_max=2, anchor_scale=1.0)
    t = _targets([[0, 0, 3, 3]], [1])                 # box (0,0)-(12,12) px, class 1 -> prior (4,4)
    base = {"cls_logits": torch.zeros(1, 16, 2), "reg": torch.zeros(1, 16, 12)}
    total0, parts0 = loss(base, t)
    assert parts0["pos"] == 1
    # predicted distances (4, 4, 8, 8) px = (0.5, 0.5, 1, 1) bins: the exact box -> GIoU 1
    good = {k: v.clone() for k, v in base.items()}
    good["reg"][0, 0] = torch.log(torch.tensor([[1.0, 1.0, 1e-6], [1.0, 1.0, 1e-6],
                                                [1e-6, 1.0, 1e-6], [1e-6, 1.0, 1e-6]])).reshape(-1)
    good["cls_logits"][0, 0, 1] = 3.0
    total1, parts1 = loss(good, t)
    assert parts1["giou"] == pytest.approx(0.0, abs=1e-4) and parts1["giou"] < parts0["giou"]
    assert parts1["dfl"] < parts0["dfl"] and float(total1) < float(total0)
