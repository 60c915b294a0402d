"""Training pieces: FairMOT targets from the pair sampler, the cross-frame ReID losses (hand
values), the whole-map ReID measure, and a short run that learns (initialising from a file:
test_train_init.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from amot_cli.detect.preprocess import Letterbox  # noqa: E402
from amot_cli.metrics.reid import ReidAccumulator, boxes_to_cells  # noqa: E402
from export.data import draw_gaussian, gaussian_radius  # noqa: E402
from export.datasets import LabelledFrame  # noqa: E402
from export.jde_small import DEFAULT_CLASSES, JDESmall  # noqa: E402
from export.losses import (PairLoss, central_cells, centre_box_giou_loss, focal_loss, gather, info_nce,  # noqa: E402
                           neighbour_targets, other_class_boost, whole_map_loss)
from export.pairs import PairSampler, SamplerConfig  # noqa: E402


def test_gaussian_radius_and_splat() -> None:
    # CenterNet's r for a 10x10 box, min IoU 0.7: min of the three quadratic roots
    assert gaussian_radius(10, 10) == pytest.approx(2.7332, abs=1e-3)  # (-28 + sqrt(1120)) / 2
    hm = np.zeros((7, 7), np.float32)
    draw_gaussian(hm, 3, 3, 2)
    assert hm[3, 3] == 1.0 and hm[3, 5] == pytest.approx(math.exp(-4 / (2 * (5 / 6) ** 2)), rel=1e-5)
    assert hm[0, 0] == 0.0 and hm[3, 6] == 0.0
    draw_gaussian(hm, 0, 0, 2)  # clipped at the border, max-merged
    assert hm[0, 0] == 1.0 and hm[3, 3] == 1.0


class _TwoFrames:
    """A source that always returns the same two hand-made frames."""

    name = "hand"

    def __init__(self, a: LabelledFrame, b: LabelledFrame) -> None:
        self.frames = (a, b)

    def pair(self, rng, max_gap):
        return self.frames


def _frame(boxes, ids, classes, ignore=(), key="s", categories=frozenset(range(1, 11))) -> LabelledFrame:
    # 128x224 image: letterboxed into 64x112 it is halved with no padding
    return LabelledFrame(np.full((128, 224, 3), 100, np.uint8), np.array(boxes, np.float64).reshape(-1, 4),
                         np.array(ids, np.int64), np.array(classes, np.int64), np.ones(len(ids), np.float32),
                         np.array(ignore, np.float64).reshape(-1, 4), key, categories)


def test_pair_sampler_targets_hand_values() -> None:
    a = _frame([[40, 40, 24, 16], [100, 8, 16, 16]], [7, 9], [4, 1], ignore=[[160, 64, 64, 64]])
    b = _frame([[48, 40, 24, 16]], [7], [4], categories=frozenset({4, 6, 9}))
    cfg = SamplerConfig(input_hw=(64, 112), crop_hw=(64, 112), scale_range=(1.0, 1.0), flip_prob=0.0)
    s = PairSampler([_TwoFrames(a, b)], DEFAULT_CLASSES, cfg, seed=0)
    batch = s.batch(1)
    assert batch["images"].shape == (2, 3, 64, 112)
    ta = {k: v[0] for k, v in batch.items()}
    tb = {k: v[1] for k, v in batch.items()}
    # car of A: letterbox x0.5 -> (20, 20, 12, 8) px -> centre (26, 24) px = cell (6.5, 6.0)
    assert ta["mask"].sum() == 2 and ta["ind"][0] == 6 * 28 + 6
    np.testing.assert_allclose(ta["wh"][0], [3.0, 2.0])
    np.testing.assert_allclose(ta["reg"][0], [0.5, 0.0])
    np.testing.assert_allclose(ta["box_cells"][0], [5.0, 5.0, 8.0, 7.0])
    assert ta["hm"][1, 6, 6] == 1.0 and ta["hm"][0, 6, 6] < 1.0  # channel 1 = car
    # ignored region (80, 32, 32, 32) px = cells x 20..27, y 8..15 (cell centres inside)
    assert ta["ignore"][8:16, 20:28].all() and ta["ignore"].sum() == 64
    # the same object has the same key in both frames, another object another key
    assert ta["keys"][0] == tb["keys"][0] != ta["keys"][1]
    assert tb["ind"][0] == 6 * 28 + 7
    np.testing.assert_array_equal(ta["hm_valid"], [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(tb["hm_valid"], [0, 1, 0, 1, 1])  # UAVDT-like: no pedestrian/van


def test_objects_too_cut_or_hidden_are_ignored_not_background() -> None:
    # 128x224 image halved into the 64x112 crop (cells 16 x 28 at stride 4).
    # 0: a bus 60 % inside the right edge -> positive, box clipped; 1: a car 20 % inside the
    # bottom edge -> its cells ignored; 2: a car hidden to visibility 0.2 -> ignored; 3: a
    # pedestrian inside 2's box -> positive, and the cells of its Gaussian are not ignored.
    f = _frame([[184, 20, 64, 24], [20, 120, 24, 40], [100, 60, 48, 32], [116, 68, 8, 8]],
               [1, 2, 3, 4], [9, 4, 4, 1])
    f.visibility[:] = [1.0, 1.0, 0.2, 1.0]
    cfg = SamplerConfig(input_hw=(64, 112), crop_hw=(64, 112), scale_range=(1.0, 1.0), flip_prob=0.0)
    t = {k: v[0] for k, v in PairSampler([_TwoFrames(f, f)], DEFAULT_CLASSES, cfg, seed=0).batch(1).items()}
    assert t["mask"].sum() == 2
    # bus: (92, 10, 32, 12) px in the crop -> clipped to x 92..112 -> cells 23..28, centre 25.5
    np.testing.assert_allclose(t["box_cells"][0], [23.0, 2.5, 28.0, 5.5])
    assert t["cls"][0] == 4 and t["ind"][0] == 4 * 28 + 25
    # car 1: (10, 60, 12, 20) px, rows 60..64 inside -> cells x 2..4 (centres 10..22 px), row 15
    assert t["ignore"][15, 2:5].all() and t["hm"][:, 15, 2:5].max() == 0
    # car 2: (50, 30, 24, 16) px -> cells x 12..17, y 7..10; the pedestrian keeps
    # its Gaussian supervised (centre (60, 36) px -> cell (15, 9)), the rest of the car's cells are ignored
    assert t["cls"][1] == 0 and t["ind"][1] == 9 * 28 + 15
    ped = t["hm"].max(axis=0) > 0
    car2 = np.zeros((16, 28), bool)
    car2[7:11, 12:18] = True
    assert ped[car2].any() and not t["ignore"][car2 & ped].any() and t["ignore"][car2 & ~ped].all()
    assert t["ignore"].sum() == (car2 & ~ped).sum() + 3


def test_focal_loss_and_gather_hand_values() -> None:
    gt = torch.zeros(1, 1, 2, 2)
    gt[0, 0, 0, 0] = 1.0
    logits = torch.zeros(1, 1, 2, 2)  # p = 0.5 everywhere
    # pos: log(.5)*(.5)^2; 3 neg cells: log(.5)*(.5)^2*(1-0)^4 -> -(4 * 0.25 * log .5) / 1
    assert float(focal_loss(logits, gt)) == pytest.approx(-math.log(0.5), rel=1e-5)
    w = torch.ones(1, 1, 2, 2)
    w[0, 0, 1, 1] = 0.0  # one ignored negative cell
    assert float(focal_loss(logits, gt, w)) == pytest.approx(-0.75 * math.log(0.5), rel=1e-5)
    feat = torch.arange(8.0).view(1, 2, 2, 2)
    np.testing.assert_allclose(gather(feat, torch.tensor([[3, 0]])).numpy(), [[[3, 7], [0, 4]]])


def test_centre_box_giou_loss_hand_values() -> None:
    # object 1: predicted 2x2 at the cell centre against a 2x4 target with the same centre:
    # inter 4, union 8, the hull is the target -> GIoU 0.5, loss 0.5
    # object 2: predicted 2x2 one cell left of a 2x2 target: inter 2, union 6, hull 3x2 = 6 ->
    # GIoU 1/3, loss 2/3; object 3 is padding (mask 0) and counts for nothing
    pred_wh = torch.tensor([[[2.0, 2.0], [2.0, 2.0], [9.0, 9.0]]])
    pred_reg = torch.tensor([[[0.5, 0.5], [0.0, 0.0], [0.0, 0.0]]])
    target_wh = torch.tensor([[[2.0, 4.0], [2.0, 2.0], [1.0, 1.0]]])
    target_reg = torch.tensor([[[0.5, 0.5], [1.0, 0.0], [0.0, 0.0]]])
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    loss = centre_box_giou_loss(pred_wh, pred_reg, target_wh, target_reg, mask)
    assert float(loss) == pytest.approx((0.5 + 2 / 3) / 2, rel=1e-5)
    # disjoint boxes: 1x1 at x 0 and 1x1 at x 2 -> IoU 0, hull 3 x 1, union 2 -> GIoU -1/3
    far = centre_box_giou_loss(torch.ones(1, 1, 2), torch.zeros(1, 1, 2), torch.ones(1, 1, 2),
                               torch.tensor([[[2.0, 0.0]]]), torch.ones(1, 1))
    assert float(far) == pytest.approx(4 / 3, rel=1e-5)
    # scale-free: the same relative error on a box 10 x larger costs the same
    big = centre_box_giou_loss(pred_wh * 10, pred_reg * 10, target_wh * 10, target_reg * 10, mask)
    assert float(big) == pytest.approx(float(loss), rel=1e-5)
    assert float(centre_box_giou_loss(pred_wh, pred_reg, target_wh, target_reg, torch.zeros(1, 3))) == 0.0


def test_neighbour_box_targets_hand_values() -> None:
    # a 4 x 5 map; A centred in cell (x 1, y 1) at offset (0.8, 0.5), size 2 x 3; B in cell (3, 1)
    # at (0.4, 0.5), size 1 x 1; a padding slot; cell (0, 0) ignored
    ind = torch.tensor([[1 * 5 + 1, 1 * 5 + 3, 0]])
    reg = torch.tensor([[[0.8, 0.5], [0.4, 0.5], [0.0, 0.0]]])
    wh = torch.tensor([[[2.0, 3.0], [1.0, 1.0], [0.0, 0.0]]])
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    ignore = torch.zeros(1, 4, 5)
    ignore[0, 0, 0] = 1.0
    cells, n_reg, n_wh, n_mask = neighbour_targets(ind, reg, wh, mask, ignore)
    assert cells.shape == (1, 24) and n_reg.shape == n_wh.shape == (1, 24, 2)
    got = {(int(c) % 5, int(c) // 5): (tuple(round(v, 4) for v in r.tolist()), tuple(s.tolist()))
           for c, r, s, m in zip(cells[0], n_reg[0], n_wh[0], n_mask[0]) if m > 0}
    # cell (2, 1) lies between the centres: 0.7 cells from A's (|(-0.2, 0.5) - 0.5|), 0.9 from
    # B's (|(1.4, 0.5) - 0.5|), so it is A's, offset (0.8 - 1, 0.5); (0, 0) is ignored, and
    # neither centre cell is a neighbour target
    assert got[(2, 1)] == ((-0.2, 0.5), (2.0, 3.0))
    assert got[(1, 0)] == ((0.8, 1.5), (2.0, 3.0)) and got[(0, 2)] == ((1.8, -0.5), (2.0, 3.0))
    assert got[(4, 2)] == ((-0.6, -0.5), (1.0, 1.0)) and got[(2, 0)][1] == (2.0, 3.0)
    assert set(got) == {(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1), (2, 2),     # A's 7
                        (3, 0), (4, 0), (4, 1), (3, 2), (4, 2)}                       # B's 5
    # the predicted boxes at those cells: exact targets cost nothing, and the loss's weight
    # scales only the neighbour term
    out = {"wh": torch.zeros(1, 2, 4, 5), "reg": torch.zeros(1, 2, 4, 5)}
    for (x, y), (r, s) in got.items():
        out["reg"][0, :, y, x], out["wh"][0, :, y, x] = torch.tensor(r), torch.tensor(s)
    p_wh, p_reg = gather(out["wh"], cells), gather(out["reg"], cells)
    assert float(centre_box_giou_loss(p_wh, p_reg, n_wh, n_reg, n_mask)) == pytest.approx(0.0, abs=1e-6)


def test_other_class_boost_hand_values() -> None:
    # 2 classes, 3 cells: a car centre (car 1), the rim of its Gaussian (car 0.5), background
    gt = torch.tensor([[[[1.0, 0.5, 0.0]], [[0.0, 0.0, 0.0]]]])
    boost = other_class_boost(gt, 3.0)
    # the car channel never pays extra on its own object; the van channel pays 1 + 2 x 1 at the
    # centre and 1 + 2 x 0.5 on the rim; background keeps 1
    np.testing.assert_allclose(boost.numpy()[0, :, 0], [[1, 1, 1], [3, 2, 1]])
    # the van channel at p = 0.5 everywhere: 3 negative cells, (1-gt)^4 = 1 each, boosted 3, 2, 1;
    # the car channel: its positive and 2 negatives (rim (1-0.5)^4, background 1); one positive
    logits = torch.zeros_like(gt)
    q = -0.25 * math.log(0.5)
    expect = q * (1 + 0.5 ** 4 + 1) + q * (3 + 2 + 1)
    assert float(focal_loss(logits, gt, None, boost)) == pytest.approx(expect, rel=1e-5)
    assert float(focal_loss(logits, gt, None, other_class_boost(gt, 1.0))) == pytest.approx(
        float(focal_loss(logits, gt)), rel=1e-6)
    # a group: a third channel (pedestrian) outside it neither pays extra nor makes others pay
    gt3 = torch.cat([gt, torch.tensor([[[[0.0, 0.0, 1.0]]]])], 1)
    group = torch.tensor([True, True, False])
    np.testing.assert_allclose(other_class_boost(gt3, 3.0, group).numpy()[0, :, 0],
                               [[1, 1, 1], [3, 2, 1], [1, 1, 1]])
    np.testing.assert_allclose(other_class_boost(gt3, 3.0).numpy()[0, :, 0], [[1, 1, 3], [3, 2, 3], [3, 2, 1]])
    # the group is configuration: a loss state saved without it (older checkpoints) still loads
    old_state = PairLoss(8, 10).state_dict()
    PairLoss(8, 10, other_class_weight=3.0, other_class_group=group).load_state_dict(old_state)


def test_whole_map_and_info_nce_hand_values() -> None:
    pos = central_cells(torch.tensor([[1.0, 0.0, 3.0, 2.0]]), torch.tensor([5]), (2, 4), 0.5)
    # central half of the box x 1..3, y 0..2: cell centres x 1.5 and 2.5, y 0.5 and 1.5
    np.testing.assert_array_equal(pos.numpy().reshape(2, 4), [[0, 1, 1, 0], [0, 1, 1, 0]])
    # a 1-d map of 3 cells with scores 0, 1, 2 (tau 1): target the last two, cell 0 ignored or not
    emb = torch.tensor([[1.0]])
    id_map = torch.tensor([[0.0, 1.0, 2.0]])
    target = torch.tensor([[False, True, True]])
    full = math.log(1 + math.e + math.e ** 2) - math.log(math.e + math.e ** 2)
    assert float(whole_map_loss(emb, id_map, target, torch.ones(3, dtype=torch.bool), 1.0)) == pytest.approx(full, rel=1e-5)
    assert float(whole_map_loss(emb, id_map, target, torch.tensor([False, True, True]), 1.0)) == pytest.approx(0.0, abs=1e-6)
    # InfoNCE: A objects (keys 1, 2), B objects (keys 2, 5, 1); scores e_a . e_b with tau 1
    ea, eb = torch.tensor([[1.0, 0.0], [0.0, 1.0]]), torch.tensor([[0.0, 1.0], [0.6, 0.8], [1.0, 0.0]])
    loss = info_nce(ea, eb, torch.tensor([1, 2]), torch.tensor([2, 5, 1]), 1.0)
    la = (-math.log(math.e / (1 + math.exp(0.6) + math.e)) - math.log(math.e / (math.e + math.exp(0.8) + 1))) / 2
    lb = (-math.log(math.e / (1 + math.e)) - math.log(math.e / (math.e + 1))) / 2  # columns keys 2 and 1
    assert float(loss) == pytest.approx(0.5 * (la + lb), rel=1e-5)
    assert info_nce(ea, eb, torch.tensor([3, 4]), torch.tensor([2, 5, 1]), 1.0) is None


def test_reid_measure_hand_values() -> None:
    lb = Letterbox(ratio=0.5, pad_x=0.0, pad_y=4.0)
    np.testing.assert_allclose(boxes_to_cells(np.array([[8.0, 8.0, 16.0, 8.0]]), lb, 4), [[1, 2, 3, 3]])
    acc = ReidAccumulator(gaps=(1,))
    a = np.zeros((2, 4, 4), np.float32)
    a[0, 1, 1] = 1.0  # object 1's centre embedding (1, 0)
    a[1, 2, 3] = 1.0  # object 2's (0, 1)
    acc.add(a, np.array([[1.0, 1.0, 2.0, 2.0], [3.0, 2.0, 4.0, 3.0]]), np.array([1, 2]))
    b = np.full((2, 4, 4), 0.01, np.float32)
    b[0, 1, 2] = 1.0  # object 1 moved one cell right and still peaks inside its box
    b[1, 0, 0] = 1.0  # object 2's peak lands in the background corner, outside its box
    b[0, 3, 3] = 0.5  # object 2's own centre cell in B looks like object 1
    b[1, 3, 3] = 0.1
    acc.add(b, np.array([[2.0, 1.0, 3.0, 2.0], [3.0, 3.0, 4.0, 4.0]]), np.array([1, 2]))
    r = acc.result()[1]
    assert r["queries"] == 2 and r["self_localisation"] == 0.5
    # nearest object of B: object 1 -> its own centre (2, 1); object 2 -> object 2's centre
    # (3, 3) scores 0.1 / |(0.5, 0.1)| against 0.01 / |(1, .01)| of object 1: right
    assert r["identity_accuracy"] == 1.0


def test_a_few_steps_lower_the_pair_losses() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (128, 224, 3), dtype=np.uint8)
    boxes = [[20, 30, 24, 16], [120, 60, 20, 14], [60, 90, 10, 22]]
    a = _frame(boxes, [1, 2, 3], [4, 5, 1])
    b = _frame([[x + 6, y + 2, w, h] for x, y, w, h in boxes], [1, 2, 3], [4, 5, 1])
    a.image_bgr = img
    b.image_bgr = np.roll(img, 6, axis=1)
    cfg = SamplerConfig(input_hw=(64, 112), crop_hw=(64, 112), scale_range=(1.0, 1.0), flip_prob=0.0)
    batch = {k: torch.from_numpy(v) for k, v in PairSampler([_TwoFrames(a, b)], DEFAULT_CLASSES, cfg).batch(1).items()}
    model = JDESmall(len(DEFAULT_CLASSES), reid_dim=32, widths=(8, 16, 16, 32, 32), neck=16)  # a small twin
    with torch.no_grad():  # the GIoU term: logged at weight 0, added x weight to the detection total
        out0 = model(batch["images"])
        (fairmot, p0), (boxed, p2) = PairLoss(32, 100)(out0, batch), PairLoss(32, 100, box_iou_weight=2.0)(out0, batch)
    assert p0["giou"] == pytest.approx(p2["giou"]) and p0["giou"] > 0
    from export.arch import JdeArch   # the progress line prints every part the loss returns

    assert set(JdeArch.loss_terms) == set(p0) - {"loss"}
    assert float(boxed - fairmot) == pytest.approx(0.5 * math.exp(1.85) * 2 * p0["giou"], rel=1e-4)
    with torch.no_grad():  # the neighbour box term likewise (logged at weight 0)
        nbw, p3 = PairLoss(32, 100, neighbour_box_weight=0.5)(out0, batch)
    assert p3["neighbour_box"] == pytest.approx(p0["neighbour_box"]) and p0["neighbour_box"] > 0
    assert float(nbw - fairmot) == pytest.approx(0.5 * math.exp(1.85) * 0.5 * p0["neighbour_box"], rel=1e-4)
    crit = PairLoss(32, 100, classifier=True, box_iou_weight=1.0)
    params = list(model.parameters()) + list(crit.parameters())
    moments = [torch.zeros_like(q) for q in params]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny net: threads only add contention on a shared machine
    try:
        first = last = None
        for _ in range(15):
            loss, parts = crit(model(batch["images"]), batch)
            for q in params:
                q.grad = None
            loss.backward()
            with torch.no_grad():  # RMSprop by hand: torch.optim's first step imports dynamo (seconds)
                for q, m in zip(params, moments):
                    if q.grad is not None:
                        m.mul_(0.9).addcmul_(q.grad, q.grad, value=0.1)
                        q.sub_(3e-3 * q.grad / (m.sqrt() + 1e-8))
            first = first or parts
            last = parts
    finally:
        torch.set_num_threads(threads)
    for k in ("loss", "hm", "wholemap", "nce", "idcls"):
        assert last[k] < 0.8 * first[k], k
    assert last["giou"] < 0.9 * first["giou"]  # from 1 (boxes of size ~0 at start): slower
    out = JDESmall(len(DEFAULT_CLASSES)).eval()(torch.zeros(1, 3, 64, 96))
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "hm": (1, 5, 16, 24), "wh": (1, 2, 16, 24), "reg": (1, 2, 16, 24), "id": (1, 128, 16, 24)}
