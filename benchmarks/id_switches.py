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

Writes benchmarks/results/id_switches.json and id_switches.md.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.metrics import clear  # noqa: E402
from amot_cli.metrics.preprocess import class_views  # noqa: E402
from amot_cli.metrics.seqdata import SeqData, build_seq_data  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from benchmarks import common  # noqa: E402
from benchmarks.common import BenchSeq, TrackerSpec  # noqa: E402

NAME = "id_switches"
ROWS = (("AMOT", "amot", TrackerConfig.preset("amot")),
        ("AMOT without MTC", "amot_nomtc", TrackerConfig.preset("amot", mtc=False)),
        ("baseline", "baseline", TrackerConfig.preset("baseline")))
CATEGORIES = ("swap", "swap, new track", "re-found by another track", "not re-found: new track")


def specs(args: argparse.Namespace) -> list[TrackerSpec]:
    return [TrackerSpec(name, cfg, 1, label) for label, name, cfg in ROWS]


def classify(data: SeqData) -> Counter:
    """Counts per category (``CATEGORIES``) of one sequence-and-class's identity switches."""
    events: list[tuple[int, int, int, int, int]] = []
    clear.eval_sequence(data, switches=events)
    first_seen = np.full(max(data.num_tracker_ids, 1), np.iinfo(np.int64).max)
    for t, ids in enumerate(data.tracker_ids):
        first_seen[ids] = np.minimum(first_seen[ids], t)
    out: Counter = Counter()
    for t, _gt, _before, after, gap in events:
        last_matched = t - gap - 1
        fresh = first_seen[after] > last_matched
        out[CATEGORIES[(2 if gap else 0) + int(fresh)]] += 1
    return out


def switch_counts(seqs: list[BenchSeq], run: common.TrackerRun) -> dict[str, dict[str, int]]:
    """``{split: {category: count, "total": n}}``, plus ``combined`` over several splits."""
    per: dict[str, Counter] = {}
    for seq in seqs:
        pred = run.tables[seq.name]
        counts = per.setdefault(seq.split, Counter())
        for _name, gt_view, pred_view in class_views(seq.gt, pred, "visdrone"):
            counts.update(classify(build_seq_data(gt_view, pred_view, seq.num_frames, seq.name, seq.name)))
    if len(per) > 1:
        per["combined"] = sum(per.values(), Counter())
    return {g: {**{c: int(n[c]) for c in CATEGORIES}, "total": int(sum(n.values()))} for g, n in per.items()}


def finish(args: argparse.Namespace, seqs: list[BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    counts = {name: switch_counts(seqs, runs[name]) for _label, name, _cfg in ROWS}

    def table(results: dict[str, Any]) -> str:
        parts = []
        for group in results[ROWS[0][1]]["metrics"]:     # each split, then combined
            body = []
            for label, name, _cfg in ROWS:
                c = counts[name][group]
                clear_ids = results[name]["metrics"][group][common.COMBINED]["IDSW"]
                body.append([label, *[c[k] for k in CATEGORIES], c["total"], clear_ids])
            parts += [f"### Identity switches by cause — {group}", "",
                      common.markdown_table(["tracker", *CATEGORIES, "total", "IDs (CLEAR)"], body), ""]
        return "\n".join(parts)

    notes = ["Categories: see the script's docstring. `total` must equal the CLEAR `IDs` column "
             "(the same matching)."]
    return common.finish_benchmark(NAME, "Identity switches by cause", args, seqs, specs(args), runs, det,
                                   detector, [table], notes, extra={"switches": counts})


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv)


if __name__ == "__main__":
    main()
