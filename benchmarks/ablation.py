"""The paper's component ablation (baseline, +AMC, +MTC, +both) and the AMC direction table.

    python benchmarks/ablation.py [--model M] [--frames 80] [--num-seqs 10]

Rows (exact configs; ``preset`` = ``TrackerConfig.preset``):

* baseline           ``preset("baseline")``: C_App through FairMOT's Kalman gate, no AMC, no MTC
* baseline, no gate  ``preset("baseline", motion_gate=False)``: plain C_App (isolates the gate)
* +AMC               ``preset("amot", mtc=False)``: C_uni form 1, both directions, no gate
* +MTC               ``preset("baseline", mtc=True)``
* +AMC +MTC (AMOT)   ``preset("amot")``
* AMC forward / backward only: ``preset("amot", mtc=False, amc_direction=...)``; "both" is +AMC
  (the paper's direction table is without MTC: its "both" row equals its +AMC row).
* AMOT / baseline, one pool: ``per_class=False``, FairMOT's class-agnostic association (a track
  keeps the class of the detection that started it) instead of the released AMOT code's
  per-class association (``TrackerConfig`` lists this and the other differences from FairMOT).

Writes benchmarks/results/ablation.json and ablation.md.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from amot_cli.tracking.config import TrackerConfig

if __package__ in (None, ""):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))
from benchmarks import common  # noqa: E402
from benchmarks.common import Table, TrackerSpec  # noqa: E402

NAME = "ablation"
P = TrackerConfig.preset


def specs(args: argparse.Namespace) -> list[TrackerSpec]:
    return [
        TrackerSpec("baseline", P("baseline"), label="baseline"),
        TrackerSpec("baseline_nogate", P("baseline", motion_gate=False), label="baseline, no Kalman gate"),
        TrackerSpec("amc", P("amot", mtc=False), label="+AMC"),
        TrackerSpec("mtc", P("baseline", mtc=True), label="+MTC"),
        TrackerSpec("amot", P("amot"), label="+AMC +MTC (AMOT)"),
        TrackerSpec("amc_forward", P("amot", mtc=False, amc_direction="forward"), label="AMC forward only"),
        TrackerSpec("amc_backward", P("amot", mtc=False, amc_direction="backward"), label="AMC backward only"),
        TrackerSpec("amot_one_pool", P("amot", per_class=False), label="AMOT, one pool"),
        TrackerSpec("baseline_one_pool", P("baseline", per_class=False), label="baseline, one pool"),
    ]


def tables() -> list[Table]:
    return [
        *common.split_tables("Component ablation (paper: AMC / MTC)",
                             [("baseline", "baseline"), ("baseline, no Kalman gate", "baseline_nogate"),
                              ("+AMC", "amc"), ("+MTC", "mtc"), ("+AMC +MTC (AMOT)", "amot")]),
        *common.split_tables("AMC direction (without MTC, as in the paper)",
                             [("none (baseline)", "baseline"), ("forward only", "amc_forward"),
                              ("backward only", "amc_backward"), ("both (+AMC)", "amc")]),
        *common.split_tables("Association per class (released AMOT code) or in one pool (FairMOT)",
                             [("AMOT, per class", "amot"), ("AMOT, one pool", "amot_one_pool"),
                              ("baseline, per class", "baseline"), ("baseline, one pool", "baseline_one_pool")]),
    ]


NOTES = [
    "baseline = `preset(\"baseline\")` (FairMOT Kalman gate on C_App, no AMC/MTC); +AMC = "
    "`preset(\"amot\", mtc=False)` (gate off, as in AMOT); +MTC = `preset(\"baseline\", mtc=True)`; "
    "AMOT = `preset(\"amot\")`. Direction rows are `preset(\"amot\", mtc=False, amc_direction=...)`.",
    "One pool = `per_class=False`: every class in one association (FairMOT's tracker); a track "
    "keeps the class of the detection that started it, and the evaluation is per class.",
]


def finish(args: argparse.Namespace, seqs: list[common.BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    return common.finish_benchmark(NAME, "Ablation: components and AMC directions", args, seqs,
                                   specs(args), runs, det, detector, tables(), NOTES)


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv)


if __name__ == "__main__":
    main()
