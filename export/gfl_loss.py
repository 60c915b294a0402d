"""NanoDet's training losses for a GFL head: ATSS label assignment, Quality Focal Loss on the
class scores, Distribution Focal Loss on the box bins and GIoU on the decoded boxes.

Written from the papers (GFL, Li et al. 2020; ATSS, Zhang et al. 2020) and checked against
hand-computed values in ``tests/test_gfl_loss.py``. Priors are the cell centres of every level,
``(x + 0.5) s, (y + 0.5) s`` in input px, in the order of the runtime decoder
(:func:`amot_cli.detect.heads.common.level_cells`: per stride, row-major).

- **ATSS** (NanoDet's assigner): each prior stands for a square anchor of side
  ``anchor_scale * s`` (NanoDet: octave base scale 5) at its centre. For every ground-truth box:
  the ``topk`` priors per level nearest to the box centre are candidates, the IoU threshold is
  mean + std (unbiased) of the candidates' anchor IoUs, and a candidate is positive when its
  IoU reaches the threshold and its centre lies inside the box. A prior positive for several
  boxes takes the one with the largest IoU.
- **QFL**: BCE(sigmoid(logit), y) * |y - sigmoid(logit)|^beta over every prior and class, with
  y = IoU(predicted box, assigned box) at the positive's class and 0 elsewhere; summed and
  divided by the number of positives. A per-(prior, class) weight drops ignored regions and the
  classes a data source does not annotate from the negatives.
- **DFL**: each side's distance in strides, y in [0, R), against its two neighbouring bins:
  (ceil - y) CE(bin floor) + (y - floor) CE(bin ceil).
- **GIoU**: 1 - GIoU(predicted box, assigned box).

GIoU and DFL are weighted per positive by its detached best class score and normalised by the
sum of those weights (GFL's choice); the total is ``qfl + 2 giou + 0.25 dfl`` (NanoDet's).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from amot_cli.detect.heads.common import level_cells


def priors(input_hw: tuple[int, int], strides: tuple[int, ...], device: torch.device | str = "cpu"
           ) -> tuple[Tensor, Tensor, Tensor]:
    """(centres_xy (N, 2) px, stride (N,) px, level (N,) index) of a multi-level head's priors."""
    cells, stride = level_cells(input_hw, tuple(strides))
    level = np.concatenate([np.full(int((stride == s).sum()), k) for k, s in enumerate(strides)])
    c = torch.as_tensor(np.array(cells) + 0.5, dtype=torch.float32, device=device)
    s = torch.as_tensor(np.array(stride), dtype=torch.float32, device=device)
    return c * s[:, None], s, torch.as_tensor(level, device=device)


def box_iou(a: Tensor, b: Tensor) -> Tensor:
    """(N, 4) x (M, 4) xyxy -> (N, M) IoU."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(2)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(1)
    return inter / (area_a[:, None] + area_b[None] - inter).clamp(min=1e-9)


def aligned_iou_giou(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """(P, 4) and (P, 4) xyxy, row by row -> (IoU (P,), GIoU (P,))."""
    lt, rb = torch.maximum(a[:, :2], b[:, :2]), torch.minimum(a[:, 2:], b[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(1)
    union = ((a[:, 2:] - a[:, :2]).clamp(min=0).prod(1) + (b[:, 2:] - b[:, :2]).clamp(min=0).prod(1)
             - inter).clamp(min=1e-9)
    iou = inter / union
    hull = (torch.maximum(a[:, 2:], b[:, 2:]) - torch.minimum(a[:, :2], b[:, :2])).clamp(min=0).prod(1)
    return iou, iou - (hull - union) / hull.clamp(min=1e-9)


def atss_assign(centres_xy: Tensor, stride: Tensor, level: Tensor, gt_xyxy: Tensor, topk: int = 9,
                anchor_scale: float = 5.0) -> Tensor:
    """centres_xy (N, 2) px, stride (N,), level (N,), gt_xyxy (M, 4) px -> (N,) index of the
    assigned box, -1 for negatives."""
    n = len(centres_xy)
    if len(gt_xyxy) == 0:
        return torch.full((n,), -1, dtype=torch.long, device=centres_xy.device)
    half = anchor_scale * stride[:, None] / 2
    anchors = torch.cat([centres_xy - half, centres_xy + half], 1)
    iou = box_iou(anchors, gt_xyxy)                                     # (N, M)
    gt_c = (gt_xyxy[:, :2] + gt_xyxy[:, 2:]) / 2
    dist = torch.cdist(centres_xy, gt_c)                                 # (N, M)
    cand = []
    for k in torch.unique(level).tolist():
        idx = (level == k).nonzero(as_tuple=True)[0]
        near = dist[idx].topk(min(topk, len(idx)), dim=0, largest=False).indices  # (k, M)
        cand.append(idx[near])
    cand_idx = torch.cat(cand)                                           # (K, M)
    cand_iou = iou.gather(0, cand_idx)
    thr = cand_iou.mean(0) + (cand_iou.std(0) if len(cand_idx) > 1 else 0.0)
    c = centres_xy[cand_idx]                                             # (K, M, 2)
    inside = torch.stack([c[..., 0] - gt_xyxy[None, :, 0], c[..., 1] - gt_xyxy[None, :, 1],
                          gt_xyxy[None, :, 2] - c[..., 0], gt_xyxy[None, :, 3] - c[..., 1]]).amin(0) > 0.01
    pos = (cand_iou >= thr[None]) & inside
    overlaps = torch.full_like(iou, -1.0)
    cols = torch.arange(len(gt_xyxy), device=iou.device)[None].expand_as(cand_idx)
    overlaps[cand_idx[pos], cols[pos]] = iou[cand_idx[pos], cols[pos]]
    best, which = overlaps.max(1)
    return torch.where(best >= 0, which, torch.full_like(which, -1))


def quality_focal_loss(logits: Tensor, label: Tensor, score: Tensor, weight: Tensor | None = None,
                       beta: float = 2.0) -> Tensor:
    """logits (N, C); label (N,) class index, -1 = negative; score (N,) IoU target of the
    positives; weight (N, C) or None -> summed loss (a scalar)."""
    sigma = logits.sigmoid()
    loss = F.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits), reduction="none") * sigma.pow(beta)
    pos = (label >= 0).nonzero(as_tuple=True)[0]
    if len(pos):
        lp, y = logits[pos, label[pos]], score[pos].to(logits.dtype)
        loss = loss.clone()
        loss[pos, label[pos]] = (F.binary_cross_entropy_with_logits(lp, y, reduction="none")
                                 * (y - lp.sigmoid()).abs().pow(beta))
    if weight is not None:
        loss = loss * weight
    return loss.sum()


def distribution_focal_loss(logits: Tensor, target: Tensor) -> Tensor:
    """logits (P, R+1) bins of one side; target (P,) distance in bins, 0 <= y < R -> (P,)."""
    left = target.floor().long()
    right = left + 1
    wl, wr = right.to(target.dtype) - target, target - left.to(target.dtype)
    return (F.cross_entropy(logits, left, reduction="none") * wl
            + F.cross_entropy(logits, right, reduction="none") * wr)


def expected_distance(logits: Tensor) -> Tensor:
    """(..., R+1) bin logits -> (...) softmax expectation over bin indices 0..R."""
    bins = torch.arange(logits.shape[-1], dtype=logits.dtype, device=logits.device)
    return (logits.softmax(-1) * bins).sum(-1)


class GflLoss(nn.Module):
    """Losses of a GFL head on the pair sampler's targets (:mod:`export.pairs`).

    Outputs: ``cls_logits`` (B, N, C), ``reg`` (B, N, 4(R+1)) over the priors of ``strides`` at
    the batch's image size. Targets used: ``mask`` (B, K), ``cls`` (B, K) class channel,
    ``box_cells`` (B, K, 4) xyxy in ``target_stride`` cells, ``ignore`` (B, h, w) at
    ``target_stride``, ``hm_valid`` (B, C) classes the frame's source annotates.
    """

    def __init__(self, strides: tuple[int, ...], reg_max: int, target_stride: int = 4, topk: int = 9,
                 anchor_scale: float = 5.0, weights: tuple[float, float, float] = (1.0, 2.0, 0.25)) -> None:
        super().__init__()
        self.strides, self.reg_max, self.target_stride = tuple(strides), reg_max, target_stride
        self.topk, self.anchor_scale, self.weights = topk, anchor_scale, weights

    def forward(self, out: dict[str, Tensor], t: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        cls_logits, reg = out["cls_logits"], out["reg"]
        b, n, c = cls_logits.shape
        hw = (t["ignore"].shape[1] * self.target_stride, t["ignore"].shape[2] * self.target_stride)
        centres, stride, level = priors(hw, self.strides, cls_logits.device)
        if len(centres) != n:
            raise ValueError(f"{n} priors in the outputs, {len(centres)} for strides {self.strides} at {hw}")
        bins = self.reg_max + 1
        # the sampler's ignored cells at each prior centre
        cell = (centres / self.target_stride).long()
        cell[:, 0].clamp_(max=t["ignore"].shape[2] - 1)
        cell[:, 1].clamp_(max=t["ignore"].shape[1] - 1)
        qfl_sum, npos = cls_logits.sum() * 0, 0
        giou_terms, dfl_terms, w_terms = [], [], []
        for i in range(b):
            keep = t["mask"][i] > 0
            gt = t["box_cells"][i][keep] * self.target_stride
            gt_cls = t["cls"][i][keep]
            assigned = atss_assign(centres, stride, level, gt, self.topk, self.anchor_scale)
            pos = (assigned >= 0).nonzero(as_tuple=True)[0]
            label = torch.full((n,), -1, dtype=torch.long, device=cls_logits.device)
            score = torch.zeros(n, device=cls_logits.device)
            ignored = t["ignore"][i][cell[:, 1], cell[:, 0]] > 0.5
            weight = (~ignored).float()[:, None] * t["hm_valid"][i][None, :]
            if len(pos):
                target = gt[assigned[pos]]
                dist = expected_distance(reg[i, pos].view(-1, 4, bins)) * stride[pos, None]
                cp = centres[pos]
                pred = torch.cat([cp - dist[:, :2], cp + dist[:, 2:]], 1)
                iou, giou = aligned_iou_giou(pred, target)
                label[pos], score[pos] = gt_cls[assigned[pos]], iou.detach().clamp(min=0)
                weight[pos] = 1.0
                w = cls_logits[i, pos].detach().sigmoid().max(1).values
                side = torch.cat([cp - target[:, :2], target[:, 2:] - cp], 1) / stride[pos, None]
                side = side.clamp(0, self.reg_max - 0.01)
                dfl = distribution_focal_loss(reg[i, pos].reshape(-1, bins), side.reshape(-1)).view(-1, 4).mean(1)
                giou_terms.append((1 - giou) * w)
                dfl_terms.append(dfl * w)
                w_terms.append(w)
                npos += len(pos)
            qfl_sum = qfl_sum + quality_focal_loss(cls_logits[i], label, score, weight)
        zero = reg.sum() * 0
        qfl = qfl_sum / max(npos, 1)
        if w_terms:
            wsum = torch.cat(w_terms).sum().clamp(min=1e-6)
            giou_l, dfl_l = torch.cat(giou_terms).sum() / wsum, torch.cat(dfl_terms).sum() / wsum
        else:
            giou_l, dfl_l = zero, zero
        total = self.weights[0] * qfl + self.weights[1] * giou_l + self.weights[2] * dfl_l
        return total, {"loss": float(total.detach()), "qfl": float(qfl.detach()), "giou": float(giou_l.detach()),
                       "dfl": float(dfl_l.detach()), "pos": float(npos) / b}


def prior_bias(p: float = 0.01) -> float:
    """Class-logit bias whose sigmoid is ``p`` (the usual start for a fresh class row)."""
    return -math.log((1 - p) / p)
