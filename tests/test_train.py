"""The default model's training pieces: FairMOT targets, losses, and a short run that learns."""
from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from export.data import SynthStream, draw_gaussian, gaussian_radius  # noqa: E402
from export.jde_small import DEFAULT_CLASSES, JDESmall  # noqa: E402
from export.losses import JDELoss, focal_loss, gather  # noqa: E402


def test_gaussian_radius_and_splat() -> None:
    # CenterNet's r for a 10x10 box, min IoU 0.7: min of the three quadratic roots
    assert gaussian_radius(10, 10) == pytest.approx(2.7332, abs=1e-3)  # (-28 + sqrt(1120)) / 2
    hm = np.zeros((7, 7), np.float32)
    draw_gaussian(hm, 3, 3, 2)
    assert hm[3, 3] == 1.0 and hm[3, 5] == pytest.approx(math.exp(-4 / (2 * (5 / 6) ** 2)), rel=1e-5)
    assert hm[0, 0] == 0.0 and hm[3, 6] == 0.0
    draw_gaussian(hm, 0, 0, 2)  # clipped at the border, max-merged
    assert hm[0, 0] == 1.0 and hm[3, 3] == 1.0


def test_targets_match_the_ground_truth() -> None:
    stream = SynthStream(seed=3, classes=DEFAULT_CLASSES, crop_hw=(128, 224), pool=1)
    x, t = stream.sample()
    assert x.shape == (3, 128, 224) and 0.0 <= x.min() and x.max() <= 1.0
    n = int(t["mask"].sum())
    assert n > 0
    hm = t["hm"].reshape(len(DEFAULT_CLASSES), -1)
    # every object's centre cell is a heatmap peak of 1 in some class channel
    assert np.all(hm[:, t["ind"][:n]].max(axis=0) == 1.0)
    assert np.all(t["wh"][:n] > 0) and np.all((t["reg"][:n] >= 0) & (t["reg"][:n] < 1))
    assert np.all(t["ids"][:n] >= 0) and np.all(t["ids"][n:] == -1)


def test_focal_loss_and_gather_hand_values() -> None:
    gt = torch.zeros(1, 1, 2, 2)
    gt[0, 0, 0, 0] = 1.0
    logits = torch.zeros(1, 1, 2, 2)  # p = 0.5 everywhere
    # pos: log(.5)*(.5)^2; 3 neg cells: log(.5)*(.5)^2*(1-0)^4 -> -(4 * 0.25 * log .5) / 1
    assert float(focal_loss(logits, gt)) == pytest.approx(-math.log(0.5), rel=1e-5)
    feat = torch.arange(8.0).view(1, 2, 2, 2)
    np.testing.assert_allclose(gather(feat, torch.tensor([[3, 0]])).numpy(), [[[3, 7], [0, 4]]])


def test_a_few_steps_lower_the_loss() -> None:
    torch.manual_seed(0)
    stream = SynthStream(seed=5, classes=DEFAULT_CLASSES, crop_hw=(128, 224), pool=1, num_ids=500)
    b = stream.batch(4)
    batch = {k: torch.from_numpy(v) for k, v in vars(b).items()}
    model = JDESmall(len(DEFAULT_CLASSES))
    crit = JDELoss(128, 500)
    opt = torch.optim.Adam(list(model.parameters()) + list(crit.parameters()), lr=2e-3)
    losses = []
    for _ in range(12):
        loss, parts = crit(model(batch["images"]), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(parts["loss"])
    assert losses[-1] < 0.7 * losses[0]
    out = model.eval()(torch.zeros(1, 3, 64, 96))
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "hm": (1, 5, 16, 24), "wh": (1, 2, 16, 24), "reg": (1, 2, 16, 24), "id": (1, 128, 16, 24)}
