"""Where each tracker's identity switches come from, on the model's real detections.

    python benchmarks/id_switches.py [--model M] [--frames 80] [--num-seqs 10] [--splits uav hard]

One detector pass over the fixed benchmark split feeds AMOT (``preset("amot")``), AMOT
without MTC and the baseline (``preset("baseline")``) in lockstep, as ``ablation.py`` does.
Every identity switch that CLEAR counts (``amot_cli.metrics.clear.eval_sequence``, VisDrone
rules, per class) is put in one category by two facts about it:

* **gap**: frames since the ground-truth object was last matched -- 0 means it was followed on
  the previous frame (a *swap* while tracked), >= 1 means it came back after a miss;
* **new track**: the tracker id that takes the object first appeared after the object was last
  matched (the tracker started a fresh track instead of re-finding the old one), else it is a
  track that already existed (it was following something else, or nothing: a *steal*).

Categories: ``swap`` (gap 0, old track), ``swap, new track`` (gap 0, a fresh track replaced
the one that followed it), ``re-found by another track`` (gap >= 1, old track), ``not
re-found: new track`` (gap >= 1, fresh track). The last one is what AMC's whole-map search
should remove; the first two are what a bad cost creates.

A second table explains AMOT's ``not re-found`` switches from the stage-1 costs themselves
(``Tracker.stage1_observer`` on a second AMOT tracker fed the same frames; its output must be
the AMOT row's). On the frame where the fresh track is confirmed -- the detection that
confirms it is the box it outputs there -- the old track's stage-1 entry for that detection
is put in one class:

* ``old track gone``: the old track was not in stage 1 (removed, expired, other class);
* ``C_App >= limit``: appearance alone would not match either;
* ``C_App < limit, vetoed`` (Tracked / Lost): appearance would match, but C_uni is over the
  limit because C_AMC * C_IOU is near 1 (form 1: C_uni >= C_AMC * C_IOU); the two columns
  after it count how often the forward peak (D_f) or the backward peak (D_b) was within
  3 sigma of the right place;
* ``C_uni < limit, lost the assignment``: the pair was admissible; the Hungarian step gave
  the detection or the track to another pairing.

A third count, across the categories: the switches **after a camera jump**, where the view moved
more than ``JUMP_PX`` between two frames in the window from the object's last match to the
switch. The scenes are re-made without drawing to read each frame's ``camera_shift_px``. A
camera jump moves every object at once, so a tracker that gates on a constant-velocity Kalman
prediction loses them all there; AMC's whole-map search need not.

Writes benchmarks/results/id_switches.json and id_switches.md.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.io.mot_text import MotTable  # noqa: E402
from amot_cli.metrics import clear  # noqa: E402
from amot_cli.metrics.preprocess import VISDRONE_EVAL_IDS, class_views  # noqa: E402
from amot_cli.metrics.seqdata import SeqData, build_seq_data  # noqa: E402
from amot_cli.synth import iter_sequence  # noqa: E402
from amot_cli.synth.writer import sequence_name, sequence_seed  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from amot_cli.tracking.costs import Stage1Costs, iou_matrix  # noqa: E402
from amot_cli.tracking.track import TrackState  # noqa: E402
from benchmarks import common  # noqa: E402
from benchmarks.common import BenchSeq, TrackerSpec  # noqa: E402

NAME = "id_switches"
ROWS = (("AMOT", "amot", TrackerConfig.preset("amot")),
        ("AMOT without MTC", "amot_nomtc", TrackerConfig.preset("amot", mtc=False)),
        ("baseline", "baseline", TrackerConfig.preset("baseline")),
        ("baseline, no Kalman gate", "baseline_nogate", TrackerConfig.preset("baseline", motion_gate=False)))
CATEGORIES = ("swap", "swap, new track", "re-found by another track", "not re-found: new track")
AFTER_JUMP = "after a camera jump"
#: a frame whose view moved more than this (image px at the centre) is a camera jump: on the `uav`
#: and `hard` presets the smooth motion (pan, rotation, zoom) moves it at most 7.2 px a frame
#: (renderer version 5) and the jumps 12-300 px
JUMP_PX = 10.0
WHY = ("old track gone", "C_App >= limit", "C_App < limit, vetoed: Tracked", "C_App < limit, vetoed: Lost",
       "vetoed, D_f <= 3 sigma", "vetoed, D_b <= 3 sigma", "C_uni < limit, lost the assignment")


def specs(args: argparse.Namespace) -> list[TrackerSpec]:
    return [TrackerSpec(name, cfg, 1, label) for label, name, cfg in ROWS]


def switch_events(data: SeqData) -> tuple[list[tuple[int, int, int, int, int]], NDArray[np.int64]]:
    """CLEAR's switch events (t, gt, before, after, gap) and each tracker id's first timestep."""
    events: list[tuple[int, int, int, int, int]] = []
    clear.eval_sequence(data, switches=events)
    first_seen = np.full(max(data.num_tracker_ids, 1), np.iinfo(np.int64).max)
    for t, ids in enumerate(data.tracker_ids):
        first_seen[ids] = np.minimum(first_seen[ids], t)
    return events, first_seen


def classify(data: SeqData, camera_shift_px: NDArray[np.float64] | None = None) -> Counter:
    """Counts per category (``CATEGORIES``) of one sequence-and-class's identity switches, and
    with ``camera_shift_px`` (T,) -- how far the view moved into each 0-based timestep -- how
    many of them came after a camera jump (``AFTER_JUMP``)."""
    events, first_seen = switch_events(data)
    out: Counter = Counter()
    for t, _gt, _before, after, gap in events:
        fresh = first_seen[after] > t - gap - 1
        out[CATEGORIES[(2 if gap else 0) + int(fresh)]] += 1
        if camera_shift_px is not None:   # the moves since the last match, at timestep t - gap - 1
            out[AFTER_JUMP] += int(camera_shift_px[t - gap: t + 1].max() > JUMP_PX)
    return out


def camera_shifts(args: argparse.Namespace) -> dict[str, NDArray[np.float64]]:
    """``{sequence name: (frames,) px the view moved into each frame}`` of every benchmark
    sequence, from its scene re-made without drawing (the writer's default size and frame rate,
    which ``ensure_split`` uses)."""
    out = {}
    for split in common.args_splits(args):
        for k in range(split.num_seqs):
            frames = iter_sequence(split.preset, sequence_seed(split.seed, k), split.frames, render=False)
            out[sequence_name(split.preset, split.seed, k)] = np.array([f.camera_shift_px for f in frames])
    return out


class Stage1Explainer(common.TrackerSink):
    """A second AMOT tracker that keeps its stage-1 costs and, per sequence, puts each
    ``not re-found`` switch in one ``WHY`` class (see the module docstring)."""

    def __init__(self, config: TrackerConfig) -> None:
        super().__init__(TrackerSpec("amot_explained", config))
        self.counts: dict[str, Counter] = {}
        self._records: dict[int, list[Stage1Costs]] = {}

    def begin(self, seq: BenchSeq) -> None:
        super().begin(seq)
        self._records = {}
        assert self._tracker is not None
        self._tracker.stage1_observer = lambda r: self._records.setdefault(r.frame_id, []).append(r)

    def end(self, seq: BenchSeq) -> None:
        super().end(seq)
        counts = self.counts.setdefault(seq.split, Counter())
        pred = self.run.tables[seq.name]
        for _name, gt_view, pred_view in class_views(seq.gt, pred, "visdrone"):
            data = build_seq_data(gt_view, pred_view, seq.num_frames, seq.name, seq.name)
            counts.update(self._why(data, pred_view))
        self._records = {}

    def _why(self, data: SeqData, pred: MotTable) -> Counter:
        cfg, out = self.run.spec.config, Counter()
        original_ids = np.unique(pred.ids)
        events, first_seen = switch_events(data)
        for t, _gt, before, after, gap in events:
            if gap == 0 or first_seen[after] <= t - gap - 1:
                continue
            old_id, new_id, frame = original_ids[before], original_ids[after], int(first_seen[after]) + 1
            row = (pred.frames == frame) & (pred.ids == new_id)
            xywh = pred.boxes_xywh[row][0]
            box = np.r_[xywh[:2], xywh[:2] + xywh[2:]][None]
            hit = [(r, int(np.flatnonzero(r.track_ids == old_id)[0]), j)
                   for r in self._records.get(frame, []) if old_id in r.track_ids
                   for j in np.flatnonzero(iou_matrix(box, r.det_boxes_xyxy)[0] > 0.99)[:1]]
            if not hit:
                out[WHY[0]] += 1
                continue
            r, i, j = hit[0]
            if r.cost[i, j] < cfg.stage1_thresh:
                out[WHY[6]] += 1
            elif r.c_app[i, j] >= cfg.stage1_thresh:
                out[WHY[1]] += 1
            else:
                out[WHY[3] if r.track_states[i] == TrackState.Lost else WHY[2]] += 1
                near = 3.0 * cfg.sigma
                out[WHY[4]] += int(r.d_forward_px is not None and r.d_forward_px[i, j] <= near)
                out[WHY[5]] += int(r.d_backward_px is not None and r.d_backward_px[j, i] <= near)
        return out


def same_rows(a: MotTable, b: MotTable) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(
        (a.frames, a.ids, a.boxes_xywh, a.classes), (b.frames, b.ids, b.boxes_xywh, b.classes)))


def extra_sinks(args: argparse.Namespace) -> list[Stage1Explainer]:
    """The explaining tracker (kept on ``args`` for ``finish``)."""
    args.stage1_explainer = Stage1Explainer(ROWS[0][2])
    return [args.stage1_explainer]


def switch_counts(seqs: list[BenchSeq], run: common.TrackerRun, shifts: dict[str, NDArray[np.float64]]
                  ) -> dict[str, dict[str, int]]:
    """``{split: {category: count, "total": n, AFTER_JUMP: m}}``, plus ``combined`` over several
    splits. shifts: ``camera_shifts``."""
    per: dict[str, Counter] = {}
    by_class: dict[str, Counter] = {}
    for seq in seqs:
        pred = run.tables[seq.name]
        counts = per.setdefault(seq.split, Counter())
        for name, gt_view, pred_view in class_views(seq.gt, pred, "visdrone"):
            data = build_seq_data(gt_view, pred_view, seq.num_frames, seq.name, seq.name)
            found = classify(data, shifts[seq.name])
            counts.update(found)
            by_class.setdefault(seq.split, Counter())[name] += sum(found[c] for c in CATEGORIES)
    if len(per) > 1:
        per["combined"] = sum(per.values(), Counter())
        by_class["combined"] = sum(by_class.values(), Counter())
    return {g: {**{c: int(n[c]) for c in CATEGORIES}, "total": int(sum(n[c] for c in CATEGORIES)),
                AFTER_JUMP: int(n[AFTER_JUMP]), "by class": {k: int(v) for k, v in by_class[g].items()}}
            for g, n in per.items()}


def finish(args: argparse.Namespace, seqs: list[BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    shifts = camera_shifts(args)
    counts = {name: switch_counts(seqs, runs[name], shifts) for _label, name, _cfg in ROWS}
    jumps: dict[str, int] = {}
    for seq in seqs:
        jumps[seq.split] = jumps.get(seq.split, 0) + int((shifts[seq.name] > JUMP_PX).sum())
    if len(jumps) > 1:
        jumps["combined"] = sum(jumps.values())

    def table(results: dict[str, Any]) -> str:
        parts = []
        for group in results[ROWS[0][1]]["metrics"]:     # each split, then combined
            body = []
            for label, name, _cfg in ROWS:
                c = counts[name][group]
                clear_ids = results[name]["metrics"][group][common.COMBINED]["IDSW"]
                body.append([label, *[c[k] for k in CATEGORIES], c["total"], clear_ids, c[AFTER_JUMP]])
            parts += [f"### Identity switches by cause — {group}", "",
                      f"{jumps[group]} camera jumps (view moved > {JUMP_PX:g} px) in "
                      f"{sum(s.num_frames for s in seqs if group in ('combined', s.split))} frames.", "",
                      common.markdown_table(["tracker", *CATEGORIES, "total", "IDs (CLEAR)", AFTER_JUMP], body),
                      ""]
        group = "combined" if "combined" in counts[ROWS[0][1]] else next(iter(counts[ROWS[0][1]]))
        names = list(VISDRONE_EVAL_IDS)
        body = [[label, *[counts[name][group]["by class"].get(k, 0) for k in names]] for label, name, _cfg in ROWS]
        parts += [f"### Identity switches per class — {group}", "",
                  common.markdown_table(["tracker", *names], body), ""]
        return "\n".join(parts)

    def why_table(_results: dict[str, Any]) -> str:
        explainer = getattr(args, "stage1_explainer", None)
        if explainer is None:
            return ""
        if not all(same_rows(explainer.run.tables[s.name], runs[ROWS[0][1]].tables[s.name]) for s in seqs):
            raise RuntimeError("the explaining tracker's output differs from the AMOT row's")
        groups = [*explainer.counts, *(["combined"] if len(explainer.counts) > 1 else [])]
        total = sum(explainer.counts.values(), Counter())
        body = [[g, counts[ROWS[0][1]][g][CATEGORIES[3]],
                 *[(total if g == "combined" else explainer.counts[g])[k] for k in WHY]] for g in groups]
        return "\n".join(["### Why AMOT did not re-find an object (stage-1 costs)", "",
                          common.markdown_table(["split", "not re-found", *WHY], body), ""])

    notes = ["Categories: see the script's docstring. `total` must equal the CLEAR `IDs` column "
             "(the same matching).",
             f"`{AFTER_JUMP}`: of `total`, the switches where the view moved more than {JUMP_PX:g} px "
             "between two frames since the object's last match."]
    explainer = getattr(args, "stage1_explainer", None)
    why = {g: dict(c) for g, c in explainer.counts.items()} if explainer is not None else {}
    return common.finish_benchmark(NAME, "Identity switches by cause", args, seqs, specs(args), runs, det,
                                   detector, [table, why_table], notes,
                                   extra={"switches": counts, "camera_jumps": jumps,
                                          "not_refound_why": why})


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv, extra_sinks=extra_sinks)


if __name__ == "__main__":
    main()
