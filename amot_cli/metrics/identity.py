"""Identity metrics (IDF1, IDP, IDR, IDTP, IDFP, IDFN), computed exactly as TrackEval.

A global one-to-one assignment between gt ids and tracker ids (each may also stay
unassigned) minimises IDFN + IDFP, where a gt/tracker box pair counts as matched when its
IoU >= 0.5. Solved with scipy ``linear_sum_assignment`` on TrackEval's (G+T) x (G+T) cost.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from amot_cli.metrics.seqdata import SeqData, average_fields, sum_fields

THRESHOLD = 0.5
COUNT_FIELDS = ("IDTP", "IDFN", "IDFP")
FLOAT_FIELDS = ("IDF1", "IDR", "IDP")

Result = dict[str, Any]


def _zeros() -> Result:
    res: Result = {field: 0 for field in COUNT_FIELDS}
    res.update({field: 0.0 for field in FLOAT_FIELDS})
    return res


def eval_sequence(data: SeqData) -> Result:
    """Identity counts and scores of one sequence."""
    res = _zeros()
    if data.num_tracker_dets == 0:
        res["IDFN"] = data.num_gt_dets
        return res
    if data.num_gt_dets == 0:
        res["IDFP"] = data.num_tracker_dets
        return res

    n_gt, n_trk = data.num_gt_ids, data.num_tracker_ids
    # (G, T) number of frames where gt id g and tracker id t overlap with IoU >= 0.5
    overlap = np.zeros((n_gt, n_trk))
    gt_count = np.zeros(n_gt)
    trk_count = np.zeros(n_trk)
    for gt_ids, trk_ids, sim in zip(data.gt_ids, data.tracker_ids, data.similarity):
        g, t = np.nonzero(sim >= THRESHOLD)
        np.add.at(overlap, (gt_ids[g], trk_ids[t]), 1)
        gt_count[gt_ids] += 1
        trk_count[trk_ids] += 1

    # rows: gt ids then one "unassigned" slot per tracker id; columns: tracker ids then one
    # "unassigned" slot per gt id. Forbidden cells cost 1e10.
    size = n_gt + n_trk
    fn_mat = np.zeros((size, size))
    fp_mat = np.zeros((size, size))
    fp_mat[n_gt:, :n_trk] = 1e10
    fn_mat[:n_gt, n_trk:] = 1e10
    fn_mat[:n_gt, :n_trk] = gt_count[:, None]
    fn_mat[np.arange(n_gt), n_trk + np.arange(n_gt)] = gt_count
    fp_mat[:n_gt, :n_trk] = trk_count[None, :]
    fp_mat[n_gt + np.arange(n_trk), np.arange(n_trk)] = trk_count
    fn_mat[:n_gt, :n_trk] -= overlap
    fp_mat[:n_gt, :n_trk] -= overlap

    rows, cols = linear_sum_assignment(fn_mat + fp_mat)
    res["IDFN"] = int(fn_mat[rows, cols].sum())
    res["IDFP"] = int(fp_mat[rows, cols].sum())
    res["IDTP"] = int(gt_count.sum() - res["IDFN"])
    return final_fields(res)


def final_fields(res: Result) -> Result:
    """IDR, IDP, IDF1 from the counts."""
    tp, fn, fp = res["IDTP"], res["IDFN"], res["IDFP"]
    res["IDR"] = tp / max(1.0, tp + fn)
    res["IDP"] = tp / max(1.0, tp + fp)
    res["IDF1"] = tp / max(1.0, tp + 0.5 * fp + 0.5 * fn)
    return res


def combine(results: list[Result]) -> Result:
    """Sequences (or classes, detection-averaged) combined: counts summed, scores recomputed."""
    return final_fields(sum_fields(results, COUNT_FIELDS, _zeros()))


def combine_class_average(results: list[Result]) -> Result:
    """Classes combined by averaging their scores (classes without any box are skipped)."""
    used = [r for r in results if r["IDTP"] + r["IDFN"] + r["IDFP"] > 0]
    return average_fields(used, COUNT_FIELDS, FLOAT_FIELDS, _zeros())
