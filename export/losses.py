"""FairMOT's training losses: CenterNet focal loss on ``hm``, L1 on ``wh``/``reg`` at object
centres, identity cross-entropy on the ReID embedding, and uncertainty-weighted task balance."""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def focal_loss(logits: Tensor, gt: Tensor) -> Tensor:
    """Penalty-reduced pixel-wise focal loss (alpha 2, beta 4); logits, gt: (B, C, H, W)."""
    pred = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = gt.eq(1).float()
    neg_w = torch.pow(1 - gt, 4)
    pos_loss = (torch.log(pred) * torch.pow(1 - pred, 2) * pos).sum()
    neg_loss = (torch.log(1 - pred) * torch.pow(pred, 2) * neg_w * (1 - pos)).sum()
    num_pos = pos.sum()
    return -(pos_loss + neg_loss) / num_pos.clamp(min=1.0)


def gather(feat: Tensor, ind: Tensor) -> Tensor:
    """(B, C, H, W) map and (B, K) flat indices -> (B, K, C) features at those cells."""
    b, c = feat.shape[:2]
    flat = feat.view(b, c, -1).permute(0, 2, 1)
    return flat.gather(1, ind.unsqueeze(2).expand(-1, -1, c))


def masked_l1(pred_map: Tensor, ind: Tensor, mask: Tensor, target: Tensor) -> Tensor:
    pred = gather(pred_map, ind)
    m = mask.unsqueeze(2).expand_as(pred)
    return F.l1_loss(pred * m, target * m, reduction="sum") / (m.sum() + 1e-4)


class JDELoss(nn.Module):
    """Total loss with learnt task uncertainties (FairMOT: s_det = -1.85, s_id = -1.05 at start)."""

    def __init__(self, reid_dim: int, num_ids: int, wh_weight: float = 0.1) -> None:
        super().__init__()
        self.classifier = nn.Linear(reid_dim, num_ids)
        self.emb_scale = math.sqrt(2) * math.log(num_ids - 1)
        self.s_det = nn.Parameter(torch.tensor(-1.85))
        self.s_id = nn.Parameter(torch.tensor(-1.05))
        self.wh_weight = wh_weight

    def forward(self, out: dict[str, Tensor], t: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        hm = focal_loss(out["hm"], t["hm"])
        wh = masked_l1(out["wh"], t["ind"], t["mask"], t["wh"])
        reg = masked_l1(out["reg"], t["ind"], t["mask"], t["reg"])
        det = hm + self.wh_weight * wh + reg
        emb = gather(out["id"], t["ind"])
        keep = (t["mask"] > 0) & (t["ids"] >= 0)
        if keep.any():
            logits = self.classifier(self.emb_scale * F.normalize(emb[keep], dim=1))
            idl = F.cross_entropy(logits, t["ids"][keep])
        else:
            idl = out["id"].sum() * 0.0
        total = 0.5 * (torch.exp(-self.s_det) * det + torch.exp(-self.s_id) * idl + self.s_det + self.s_id)
        return total, {k: float(v.detach()) for k, v in
                       (("loss", total), ("hm", hm), ("wh", wh), ("reg", reg), ("id", idl))}
