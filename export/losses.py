"""FairMOT's training losses: CenterNet focal loss on ``hm``, L1 on ``wh``/``reg`` at object
centres (optionally with a GIoU term on the same boxes, and optionally at the 8 cells around
each centre too), identity cross-entropy on the ReID embedding, and uncertainty-weighted task
balance; plus the pair losses AMC needs (``PairLoss``)."""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from export.gfl_loss import aligned_iou_giou


def focal_loss(logits: Tensor, gt: Tensor, weight: Tensor | None = None,
               neg_boost: Tensor | None = None) -> Tensor:
    """Penalty-reduced pixel-wise focal loss (alpha 2, beta 4); logits, gt: (B, C, H, W);
    weight: broadcastable to them (0 = a cell or class that is not supervised), or None;
    neg_boost: (B, C, H, W) extra factor on the negative term only (see ``other_class_boost``)."""
    pred = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = gt.eq(1).float()
    neg_w = torch.pow(1 - gt, 4)
    if neg_boost is not None:
        neg_w = neg_w * neg_boost
    if weight is not None:
        pos, neg_w = pos * weight, neg_w * weight
    pos_loss = (torch.log(pred) * torch.pow(1 - pred, 2) * pos).sum()
    neg_loss = (torch.log(1 - pred) * torch.pow(pred, 2) * neg_w * (1 - gt.eq(1).float())).sum()
    num_pos = (gt.eq(1).float() * (weight > 0).float()).sum() if weight is not None else pos.sum()
    return -(pos_loss + neg_loss) / num_pos.clamp(min=1.0)


def other_class_boost(gt: Tensor, factor: float, group: Tensor | None = None) -> Tensor:
    """(B, C, H, W) heatmap targets -> the factor on each channel's negative loss: 1 + (factor - 1)
    x the largest target of the *other* channels at that cell. So a van channel that fires on a
    car's centre pays ``factor`` times the usual penalty there (and on the car's Gaussian, less
    towards its rim), while the background keeps 1: the classes' look-alikes become the
    hard negatives of the class heatmaps. group (C,) bool: only these channels compete (the
    others keep 1 and do not count as "other" either); None = all channels."""
    if group is not None:
        gt = gt * group.to(gt.dtype)[None, :, None, None]
    if gt.shape[1] < 2:
        return torch.ones_like(gt)
    top2 = gt.topk(2, dim=1).values
    first, second = top2[:, :1], top2[:, 1:2]
    others = torch.where(gt >= first, second, first)
    boost = 1 + (factor - 1) * others
    return boost if group is None else torch.where(group[None, :, None, None], boost, torch.ones_like(boost))


def gather(feat: Tensor, ind: Tensor) -> Tensor:
    """(B, C, H, W) map and (B, K) flat indices -> (B, K, C) features at those cells."""
    b, c = feat.shape[:2]
    flat = feat.view(b, c, -1).permute(0, 2, 1)
    return flat.gather(1, ind.unsqueeze(2).expand(-1, -1, c))


def masked_l1(pred: Tensor, mask: Tensor, target: Tensor) -> Tensor:
    """L1 over the real objects: pred, target (B, K, C) at the objects' centre cells, mask (B, K)."""
    m = mask.unsqueeze(2).expand_as(pred)
    return F.l1_loss(pred * m, target * m, reduction="sum") / (m.sum() + 1e-4)


def centre_box_giou_loss(pred_wh: Tensor, pred_reg: Tensor, target_wh: Tensor, target_reg: Tensor,
                         mask: Tensor) -> Tensor:
    """Mean over the objects of 1 - GIoU between the box predicted at each object's centre cell
    and its target box (Rezatofighi et al. 2019). Boxes are centre = the cell + offset, size =
    (w, h), all in feature cells, and the cell is shared, so only the offsets enter.

    pred_wh, target_wh (B, K, 2) w, h in cells; pred_reg, target_reg (B, K, 2) x, y offsets of
    the centre in its cell; mask (B, K), 1 for a real object. Unlike the L1 on ``wh``, the loss
    does not grow with the box: a 2-cell miss on a 4-cell pedestrian costs what a 10-cell miss
    on a 20-cell bus does. A negative predicted size counts as 0."""
    m = mask > 0
    if not m.any():
        return pred_wh.sum() * 0.0

    def xyxy(wh: Tensor, reg: Tensor) -> Tensor:
        half = wh[m].clamp(min=0) / 2
        return torch.cat([reg[m] - half, reg[m] + half], 1)
    _, giou = aligned_iou_giou(xyxy(pred_wh, pred_reg), xyxy(target_wh, target_reg))
    return (1 - giou).mean()


NEIGHBOURS = ((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1))


def neighbour_targets(ind: Tensor, reg: Tensor, wh: Tensor, mask: Tensor, ignore: Tensor
                      ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Box targets at the 8 cells around each object's centre cell, for a peak that lands one
    cell off the centre (measured on ``hard`` pedestrians with the stage 9 model: 8 % of the
    found ones peak off-centre, and 85 of their 154 misplaced boxes do): there the regression
    must still point at the object, so the target offset is the centre's minus the step
    (values in [-1, 2) instead of [0, 1)) and the size is the object's. A cell that is some
    object's centre cell, is ignored, or lies outside the map gets no target; a cell next to
    several centres serves the nearest (sub-cell distance, cell centre to box centre).
    Tried once (models/README.md, section 10): the boxes there learnt, the AP did not rise,
    because half of those off-centre peaks are a neighbouring object's.

    ind (B, K) flat centre cells; reg, wh (B, K, 2); mask (B, K) 1 = real object; ignore
    (B, H, W) 1 = ignored cell. Returns (B, 8K) cells, (B, 8K, 2) offsets, (B, 8K, 2) sizes and
    (B, 8K) mask, neighbour-major (entry n * K + k is neighbour n of object k)."""
    b, k = ind.shape
    h, w = ignore.shape[-2:]
    step = torch.tensor(NEIGHBOURS, dtype=reg.dtype, device=reg.device)            # (8, 2)
    gx, gy = (ind % w)[:, None], (ind // w)[:, None]                                 # (B, 1, K)
    nx, ny = gx + step[:, 0, None].long(), gy + step[:, 1, None].long()              # (B, 8, K)
    inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h) & (mask[:, None] > 0)
    cell = (ny.clamp(0, h - 1) * w + nx.clamp(0, w - 1))
    n_reg = reg[:, None] - step[None, :, None]                                       # (B, 8, K, 2)
    dist = (n_reg - 0.5).norm(dim=-1)    # cell centre -> object centre, in cells
    flat = cell.reshape(b, -1)
    centre = torch.zeros(b, h * w, dtype=torch.bool, device=ind.device)
    centre.scatter_(1, ind, mask > 0)
    ok = inside.reshape(b, -1) & ~centre.gather(1, flat) & (ignore.reshape(b, -1).gather(1, flat) < 0.5)
    d = torch.where(ok, dist.reshape(b, -1), torch.full_like(dist.reshape(b, -1), float("inf")))
    nearest = torch.full((b, h * w), float("inf"), dtype=d.dtype, device=d.device)
    nearest.scatter_reduce_(1, flat, d, reduce="amin")
    ok = ok & (d <= nearest.gather(1, flat))
    return flat, n_reg.reshape(b, -1, 2), wh[:, None].expand(-1, 8, -1, -1).reshape(b, -1, 2), ok.float()


def central_cells(box_cells: Tensor, ind: Tensor, hw: tuple[int, int], fraction: float) -> Tensor:
    """(N, 4) boxes x1 y1 x2 y2 in feature cells and (N,) centre cells -> (N, H*W) bool: cells
    whose centre lies in the central ``fraction`` of the box (always the centre cell too)."""
    h, w = hw
    cx, cy = (box_cells[:, 0] + box_cells[:, 2]) / 2, (box_cells[:, 1] + box_cells[:, 3]) / 2
    hx, hy = (box_cells[:, 2] - box_cells[:, 0]) * fraction / 2, (box_cells[:, 3] - box_cells[:, 1]) * fraction / 2
    xs = torch.arange(w, device=box_cells.device, dtype=box_cells.dtype) + 0.5
    ys = torch.arange(h, device=box_cells.device, dtype=box_cells.dtype) + 0.5
    inx = (xs[None] - cx[:, None]).abs() <= hx[:, None]
    iny = (ys[None] - cy[:, None]).abs() <= hy[:, None]
    pos = (iny[:, :, None] & inx[:, None, :]).reshape(len(box_cells), h * w)
    pos[torch.arange(len(ind), device=ind.device), ind] = True
    return pos


def whole_map_loss(emb: Tensor, id_map: Tensor, pos: Tensor, valid: Tensor, tau: float) -> Tensor:
    """Multi-positive cross-entropy of each query over every cell of a map.

    emb (N, D) unit queries; id_map (D, H*W) unit embeddings; pos (N, H*W) target cells;
    valid (H*W,) cells in the softmax (background included, ignored regions out).
    Returns the mean over N of -log(sum_pos exp(s / tau) / sum_valid exp(s / tau)).
    """
    logits = emb @ id_map / tau
    logits = logits.masked_fill(~(valid[None] | pos), float("-inf"))
    return (torch.logsumexp(logits, 1) - torch.logsumexp(logits.masked_fill(~pos, float("-inf")), 1)).mean()


def info_nce(emb_a: Tensor, emb_b: Tensor, keys_a: Tensor, keys_b: Tensor, tau: float) -> Tensor | None:
    """Symmetric InfoNCE among all objects of the batch: each object of an A frame against every
    object of the B frames (and back); its own identity is the positive, every other object
    (look-alikes of the same scene included) a negative. emb_* (N*, D) unit; keys_* (N*,)."""
    same = keys_a[:, None] == keys_b[None, :]
    rows, cols = same.any(1), same.any(0)
    if not rows.any():
        return None
    logits = emb_a @ emb_b.T / tau
    la = F.cross_entropy(logits[rows], same[rows].float().argmax(1))
    lb = F.cross_entropy(logits.T[cols], same.T[cols].float().argmax(1))
    return 0.5 * (la + lb)


class PairLoss(nn.Module):
    """Detection losses on every frame + the cross-frame ReID losses on each pair (2i, 2i+1).

    id = whole-map cross-entropy (A -> B and B -> A, mean) + InfoNCE among the batch's objects
    (+ FairMOT's identity classifier cross-entropy when ``classifier``). The detection and id
    totals are balanced by FairMOT's learnt task uncertainties. class_weights (C,): per-class
    weight of the heatmap loss. other_class_weight: factor on a class channel's negative loss
    on other classes' objects (1 = FairMOT's loss; ``other_class_boost``), among the channels
    of other_class_group (C,) bool (None = all). positive_fraction:
    central share of a box whose cells are the whole-map targets. box_iou_weight: weight of
    ``centre_box_giou_loss`` beside FairMOT's L1 terms (0 = FairMOT's detection loss; the
    term is logged either way). neighbour_box_weight: weight of the same box terms (L1 and
    GIoU) at the 8 cells around each centre (``neighbour_targets``; 0 = centre cells only,
    FairMOT's rule).
    """

    def __init__(self, reid_dim: int, num_ids: int, classifier: bool = False, tau: float = 0.07,
                 wh_weight: float = 0.1, class_weights: Tensor | None = None,
                 positive_fraction: float = 0.5, other_class_weight: float = 1.0,
                 other_class_group: Tensor | None = None, box_iou_weight: float = 0.0,
                 neighbour_box_weight: float = 0.0) -> None:
        super().__init__()
        self.other_class_weight, self.box_iou_weight = other_class_weight, box_iou_weight
        self.neighbour_box_weight = neighbour_box_weight
        # configuration, not learnt state: not saved, so checkpoints from before it still resume
        self.register_buffer("other_class_group", other_class_group if other_class_group is not None
                             else torch.ones(0, dtype=torch.bool), persistent=False)
        self.classifier = nn.Linear(reid_dim, num_ids) if classifier else None
        self.emb_scale = math.sqrt(2) * math.log(max(num_ids - 1, 2))
        self.s_det = nn.Parameter(torch.tensor(-1.85))
        self.s_id = nn.Parameter(torch.tensor(-1.05))
        self.tau, self.wh_weight, self.fraction = tau, wh_weight, positive_fraction
        self.register_buffer("class_weights", class_weights if class_weights is not None else torch.ones(0))

    def forward(self, out: dict[str, Tensor], t: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        weight = (1 - t["ignore"])[:, None] * t["hm_valid"][:, :, None, None]
        if self.class_weights.numel():
            weight = weight * self.class_weights[None, :, None, None]
        group = self.other_class_group if self.other_class_group.numel() else None
        boost = other_class_boost(t["hm"], self.other_class_weight, group) if self.other_class_weight != 1 else None
        hm = focal_loss(out["hm"], t["hm"], weight, boost)
        pred_wh, pred_reg = gather(out["wh"], t["ind"]), gather(out["reg"], t["ind"])  # (B, K, 2) each
        wh = masked_l1(pred_wh, t["mask"], t["wh"])
        reg = masked_l1(pred_reg, t["mask"], t["reg"])
        giou = centre_box_giou_loss(pred_wh, pred_reg, t["wh"], t["reg"], t["mask"])
        det = hm + self.wh_weight * wh + reg + self.box_iou_weight * giou
        n_ind, n_reg, n_wh, n_mask = neighbour_targets(t["ind"], t["reg"], t["wh"], t["mask"], t["ignore"])
        p_wh, p_reg = gather(out["wh"], n_ind), gather(out["reg"], n_ind)
        nb = (self.wh_weight * masked_l1(p_wh, n_mask, n_wh) + masked_l1(p_reg, n_mask, n_reg)
              + self.box_iou_weight * centre_box_giou_loss(p_wh, p_reg, n_wh, n_reg, n_mask))  # logged either way
        det = det + self.neighbour_box_weight * nb
        emb_map = F.normalize(out["id"], dim=1)
        b, d, h, w = emb_map.shape
        flat = emb_map.view(b, d, h * w)
        emb = gather(emb_map, t["ind"])  # (B, K, D) unit
        zero = out["id"].sum() * 0.0
        wm_terms: list[Tensor] = []
        qa, qb, ka, kb = [], [], [], []
        for i in range(0, b - 1, 2):
            for src, dst in ((i, i + 1), (i + 1, i)):
                ms, md = t["mask"][src] > 0, t["mask"][dst] > 0
                same = t["keys"][src][ms][:, None] == t["keys"][dst][md][None, :]
                q_idx, t_idx = same.nonzero(as_tuple=True)
                if len(q_idx):
                    pos = central_cells(t["box_cells"][dst][md][t_idx], t["ind"][dst][md][t_idx], (h, w), self.fraction)
                    valid = t["ignore"][dst].view(-1) < 0.5
                    wm_terms.append(whole_map_loss(emb[src][ms][q_idx], flat[dst], pos, valid, self.tau))
            ma, mb = t["mask"][i] > 0, t["mask"][i + 1] > 0
            qa.append(emb[i][ma]), qb.append(emb[i + 1][mb]), ka.append(t["keys"][i][ma]), kb.append(t["keys"][i + 1][mb])
        wm = torch.stack(wm_terms).mean() if wm_terms else zero
        nce = info_nce(torch.cat(qa), torch.cat(qb), torch.cat(ka), torch.cat(kb), self.tau) if qa else None
        nce = zero if nce is None else nce
        idl = wm + nce
        cls = zero
        if self.classifier is not None:
            keep = (t["mask"] > 0) & (t["ids"] >= 0)
            if keep.any():
                cls = F.cross_entropy(self.classifier(self.emb_scale * emb[keep]), t["ids"][keep])
            idl = idl + cls
        total = 0.5 * (torch.exp(-self.s_det) * det + torch.exp(-self.s_id) * idl + self.s_det + self.s_id)
        terms = (("loss", total), ("hm", hm), ("wh", wh), ("reg", reg), ("giou", giou), ("neighbour_box", nb),
                 ("wholemap", wm), ("nce", nce), ("idcls", cls))
        return total, {k: float(v.detach()) for k, v in terms}
