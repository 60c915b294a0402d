"""HOTA metrics (HOTA, DetA, AssA, LocA, DetRe, DetPr, AssRe, AssPr, OWTA), exactly as TrackEval
(1.3.0 field names: OWTA = sqrt(DetRe * AssA), called RHOTA in older releases).

For each localisation threshold alpha in 0.05, 0.10, ..., 0.95 (19 values) a per-frame
Hungarian matching maximises ``global_alignment(g, t) * IoU``; a matched pair counts as a
true positive when IoU >= alpha. Arrays of shape (19,) hold the per-alpha values; the reported
HOTA etc. are their mean (TrackEval's summaries). Values are fractions (not percent).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from amot_cli.metrics.seqdata import EPS, SeqData

ALPHAS: NDArray[np.float64] = np.arange(0.05, 0.99, 0.05)
COUNT_FIELDS = ("HOTA_TP", "HOTA_FN", "HOTA_FP")
ARRAY_FIELDS = ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA")
SCALAR_FIELDS = ("HOTA(0)", "LocA(0)", "HOTALocA(0)")

Result = dict[str, Any]


def _zeros() -> Result:
    res: Result = {field: np.zeros(ALPHAS.size) for field in ARRAY_FIELDS + COUNT_FIELDS}
    res.update({field: 0.0 for field in SCALAR_FIELDS})
    return res


def eval_sequence(data: SeqData) -> Result:
    """HOTA arrays (19,) of one sequence."""
    res = _zeros()
    if data.num_tracker_dets == 0 or data.num_gt_dets == 0:
        side = "HOTA_FN" if data.num_tracker_dets == 0 else "HOTA_FP"
        res[side] = np.full(ALPHAS.size, float(max(data.num_gt_dets, data.num_tracker_dets)))
        res["LocA"] = np.ones(ALPHAS.size)
        res["LocA(0)"] = 1.0
        return res

    n_gt, n_trk = data.num_gt_ids, data.num_tracker_ids
    # Global alignment: soft (IoU-weighted) co-occurrence of every gt id / tracker id pair.
    potential = np.zeros((n_gt, n_trk))
    gt_count = np.zeros((n_gt, 1))
    trk_count = np.zeros((1, n_trk))
    for gt_ids, trk_ids, sim in zip(data.gt_ids, data.tracker_ids, data.similarity):
        denom = sim.sum(0)[None, :] + sim.sum(1)[:, None] - sim
        sim_iou = np.zeros_like(sim)
        ok = denom > 0 + EPS
        sim_iou[ok] = sim[ok] / denom[ok]
        potential[gt_ids[:, None], trk_ids[None, :]] += sim_iou
        gt_count[gt_ids] += 1
        trk_count[0, trk_ids] += 1
    alignment = potential / (gt_count + trk_count - potential)

    # Per-frame matching; keep every matched pair with its IoU, thresholds applied after.
    pair_gt: list[NDArray[np.int64]] = []
    pair_trk: list[NDArray[np.int64]] = []
    pair_sim: list[NDArray[np.float64]] = []
    for gt_ids, trk_ids, sim in zip(data.gt_ids, data.tracker_ids, data.similarity):
        if gt_ids.size == 0 or trk_ids.size == 0:
            continue
        score = alignment[gt_ids[:, None], trk_ids[None, :]] * sim
        rows, cols = linear_sum_assignment(-score)
        pair_gt.append(gt_ids[rows])
        pair_trk.append(trk_ids[cols])
        pair_sim.append(sim[rows, cols])
    m_gt = np.concatenate(pair_gt) if pair_gt else np.zeros(0, np.int64)
    m_trk = np.concatenate(pair_trk) if pair_trk else np.zeros(0, np.int64)
    m_sim = np.concatenate(pair_sim) if pair_sim else np.zeros(0)

    above = m_sim[None, :] >= ALPHAS[:, None] - EPS          # (19, M)
    tp = above.sum(axis=1).astype(np.float64)
    res["HOTA_TP"] = tp
    res["HOTA_FN"] = data.num_gt_dets - tp
    res["HOTA_FP"] = data.num_tracker_dets - tp
    loc_sum = (above * m_sim[None, :]).sum(axis=1)

    pair_key = m_gt * n_trk + m_trk
    for a in range(ALPHAS.size):
        keys, matches = np.unique(pair_key[above[a]], return_counts=True)
        g, t = keys // n_trk, keys % n_trk
        gc, tc = gt_count[g, 0], trk_count[0, t]
        weight = max(1.0, tp[a])
        res["AssA"][a] = np.sum(matches * (matches / np.maximum(1, gc + tc - matches))) / weight
        res["AssRe"][a] = np.sum(matches * (matches / np.maximum(1, gc))) / weight
        res["AssPr"][a] = np.sum(matches * (matches / np.maximum(1, tc))) / weight

    res["LocA"] = np.maximum(1e-10, loc_sum) / np.maximum(1e-10, tp)
    return final_fields(res)


def final_fields(res: Result) -> Result:
    """Detection scores and HOTA from the counts and AssA (TrackEval ``_compute_final_fields``)."""
    tp, fn, fp = res["HOTA_TP"], res["HOTA_FN"], res["HOTA_FP"]
    res["DetRe"] = tp / np.maximum(1, tp + fn)
    res["DetPr"] = tp / np.maximum(1, tp + fp)
    res["DetA"] = tp / np.maximum(1, tp + fn + fp)
    res["HOTA"] = np.sqrt(res["DetA"] * res["AssA"])
    res["OWTA"] = np.sqrt(res["DetRe"] * res["AssA"])
    res["HOTA(0)"] = float(res["HOTA"][0])
    res["LocA(0)"] = float(res["LocA"][0])
    res["HOTALocA(0)"] = res["HOTA(0)"] * res["LocA(0)"]
    return res


def combine(results: list[Result]) -> Result:
    """Sequences (or classes, detection-averaged) combined: counts summed, association
    scores and LocA averaged with weights HOTA_TP."""
    res = _zeros()
    for field in COUNT_FIELDS:
        res[field] = sum((r[field] for r in results), np.zeros(ALPHAS.size))
    weight = np.maximum(1.0, res["HOTA_TP"])
    for field in ("AssRe", "AssPr", "AssA"):
        res[field] = sum((r[field] * r["HOTA_TP"] for r in results), np.zeros(ALPHAS.size)) / weight
    loc_sum = sum((r["LocA"] * r["HOTA_TP"] for r in results), np.zeros(ALPHAS.size))
    res["LocA"] = np.maximum(1e-10, loc_sum) / np.maximum(1e-10, res["HOTA_TP"])
    return final_fields(res)


def combine_class_average(results: list[Result]) -> Result:
    """Classes combined by averaging their arrays (classes without any box are skipped)."""
    used = [r for r in results
            if (r["HOTA_TP"] + r["HOTA_FN"] + r["HOTA_FP"] > 0 + EPS).any()]
    res = _zeros()
    for field in COUNT_FIELDS:
        res[field] = sum((r[field] for r in used), np.zeros(ALPHAS.size))
    for field in ARRAY_FIELDS:
        res[field] = (np.mean([r[field] for r in used], axis=0) if used
                      else np.full(ALPHAS.size, np.nan))
    for field in SCALAR_FIELDS:
        res[field] = float(np.mean([r[field] for r in used])) if used else float("nan")
    return res


def summary(res: Result) -> dict[str, float | list[int]]:
    """Reported values: arrays as their mean over alphas, counts per alpha as int lists."""
    out: dict[str, float | list[int]] = {}
    for field in ARRAY_FIELDS:
        out[field] = float(np.mean(res[field]))
    for field in SCALAR_FIELDS:
        out[field] = float(res[field])
    for field in COUNT_FIELDS:
        out[field] = [int(round(v)) for v in np.asarray(res[field]).tolist()]
    return out
