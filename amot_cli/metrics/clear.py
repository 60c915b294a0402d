"""CLEAR MOT metrics (MOTA, MOTP, MT/PT/ML, Frag, IDSW, ...), computed exactly as TrackEval.

Per frame, gt and tracker boxes are matched with the Hungarian algorithm (scipy
``linear_sum_assignment``) on ``1000 * continues_previous_match + IoU``, pairs with
IoU < 0.5 excluded; so a gt keeps the tracker id it had on the previous frame whenever
possible, and IoU is maximised otherwise. An id switch is a match whose tracker id differs
from the last tracker id matched to that gt (any number of frames before). MT / ML / PT:
tracked ratio > 0.8 / < 0.2 / otherwise. Values are fractions (not percent).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from amot_cli.metrics.seqdata import EPS, SeqData, average_fields, sum_fields

THRESHOLD = 0.5
COUNT_FIELDS = ("CLR_TP", "CLR_FN", "CLR_FP", "IDSW", "MT", "PT", "ML", "Frag", "CLR_Frames")
SUMMED_FIELDS = COUNT_FIELDS + ("MOTP_sum",)
FLOAT_FIELDS = ("MOTA", "MOTP", "MODA", "CLR_Re", "CLR_Pr", "MTR", "PTR", "MLR", "sMOTA",
                "CLR_F1", "FP_per_frame", "MOTAL", "MOTP_sum")

Result = dict[str, Any]


def _zeros() -> Result:
    res: Result = {field: 0 for field in COUNT_FIELDS}
    res.update({field: 0.0 for field in FLOAT_FIELDS})
    return res


def eval_sequence(data: SeqData, switches: list[tuple[int, int, int, int, int]] | None = None) -> Result:
    """CLEAR counts and scores of one sequence.

    switches: if given, one ``(frame index t, gt id, previous tracker id, new tracker id,
    frames since the gt id was last matched)`` tuple is appended per identity switch (contiguous
    ids of ``data``; t 0-based), for diagnostics (``benchmarks/id_switches.py``).
    """
    res = _zeros()
    if data.num_tracker_dets == 0:  # TrackEval returns these without final fields
        res["CLR_FN"] = data.num_gt_dets
        res["ML"] = data.num_gt_ids
        res["MLR"] = 1.0
        return res
    if data.num_gt_dets == 0:
        res["CLR_FP"] = data.num_tracker_dets
        res["MLR"] = 1.0
        return res

    n_ids = data.num_gt_ids
    gt_frames = np.zeros(n_ids)        # frames where each gt id is present
    gt_matched = np.zeros(n_ids)       # frames where it is matched
    gt_frag = np.zeros(n_ids)          # number of tracked stretches
    last_tracker = np.full(n_ids, np.nan)       # last matched tracker id (for IDSW)
    prev_frame_tracker = np.full(n_ids, np.nan)  # tracker id matched on the previous frame
    last_matched_t = np.full(n_ids, -1)          # frame index of the last match (diagnostics)
    tp = fn = fp = idsw = 0
    motp_sum = 0.0
    for t, (gt_ids, trk_ids, sim) in enumerate(zip(data.gt_ids, data.tracker_ids, data.similarity)):
        if gt_ids.size == 0:
            fp += trk_ids.size
            continue
        if trk_ids.size == 0:
            fn += gt_ids.size
            gt_frames[gt_ids] += 1
            continue
        continues = trk_ids[None, :] == prev_frame_tracker[gt_ids][:, None]
        score = 1000 * continues + sim
        score[sim < THRESHOLD - EPS] = 0
        rows, cols = linear_sum_assignment(-score)
        keep = score[rows, cols] > 0 + EPS
        rows, cols = rows[keep], cols[keep]
        matched_gt, matched_trk = gt_ids[rows], trk_ids[cols]

        before = last_tracker[matched_gt]
        switched = ~np.isnan(before) & (matched_trk != before)
        idsw += int(np.sum(switched))
        if switches is not None:
            for g, b, a in zip(matched_gt[switched], before[switched], matched_trk[switched]):
                switches.append((t, int(g), int(b), int(a), t - int(last_matched_t[g]) - 1))
        last_matched_t[matched_gt] = t

        gt_frames[gt_ids] += 1
        gt_matched[matched_gt] += 1
        was_untracked = np.isnan(prev_frame_tracker)
        last_tracker[matched_gt] = matched_trk
        prev_frame_tracker[:] = np.nan
        prev_frame_tracker[matched_gt] = matched_trk
        gt_frag += was_untracked & ~np.isnan(prev_frame_tracker)

        tp += rows.size
        fn += gt_ids.size - rows.size
        fp += trk_ids.size - rows.size
        if rows.size:
            motp_sum += sum(sim[rows, cols])  # sequential sum, as TrackEval

    present = gt_frames > 0
    ratio = gt_matched[present] / gt_frames[present]
    res.update(CLR_TP=tp, CLR_FN=fn, CLR_FP=fp, IDSW=idsw, MOTP_sum=motp_sum,
               CLR_Frames=data.num_timesteps)
    res["MT"] = int(np.sum(ratio > 0.8))
    res["PT"] = int(np.sum(ratio >= 0.2)) - res["MT"]
    res["ML"] = n_ids - res["MT"] - res["PT"]
    res["Frag"] = int(np.sum(gt_frag[gt_frag > 0] - 1))
    return final_fields(res)


def final_fields(res: Result) -> Result:
    """Scores that depend only on the counts (TrackEval ``_compute_final_fields``)."""
    tp, fn, fp, idsw = res["CLR_TP"], res["CLR_FN"], res["CLR_FP"], res["IDSW"]
    n_ids = res["MT"] + res["ML"] + res["PT"]
    res["MTR"] = res["MT"] / max(1.0, n_ids)
    res["MLR"] = res["ML"] / max(1.0, n_ids)
    res["PTR"] = res["PT"] / max(1.0, n_ids)
    res["CLR_Re"] = tp / max(1.0, tp + fn)
    res["CLR_Pr"] = tp / max(1.0, tp + fp)
    res["MODA"] = (tp - fp) / max(1.0, tp + fn)
    res["MOTA"] = (tp - fp - idsw) / max(1.0, tp + fn)
    res["MOTP"] = res["MOTP_sum"] / max(1.0, tp)
    res["sMOTA"] = (res["MOTP_sum"] - fp - idsw) / max(1.0, tp + fn)
    res["CLR_F1"] = tp / max(1.0, tp + 0.5 * fn + 0.5 * fp)
    res["FP_per_frame"] = fp / max(1.0, res["CLR_Frames"])
    safe_log_idsw = float(np.log10(idsw)) if idsw > 0 else idsw
    res["MOTAL"] = (tp - fp - safe_log_idsw) / max(1.0, tp + fn)
    return res


def combine(results: list[Result]) -> Result:
    """Sequences (or classes, detection-averaged) combined: counts summed, scores recomputed."""
    return final_fields(sum_fields(results, SUMMED_FIELDS, _zeros()))


def combine_class_average(results: list[Result]) -> Result:
    """Classes combined by averaging their scores (classes without any box are skipped)."""
    used = [r for r in results if r["CLR_TP"] + r["CLR_FN"] + r["CLR_FP"] > 0]
    return average_fields(used, COUNT_FIELDS, FLOAT_FIELDS, _zeros())
