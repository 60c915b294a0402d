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
    ]


def tables() -> list[Table]:
    return [
        *common.split_tables("Component ablation (paper: AMC / MTC)",
                             [("baseline", "baseline"), ("baseline, no Kalman gate", "baseline_nogate"),
                              ("+AMC", "amc"), ("+MTC", "mtc"), ("+AMC +MTC (AMOT)", "amot")]),
        *common.split_tables("AMC direction (without MTC, as in the paper)",
                             [("none (baseline)", "baseline"), ("forward only", "amc_forward"),
                              ("backward only", "amc_backward"), ("both (+AMC)", "amc")]),
    ]


NOTES = [
    "baseline = `preset(\"baseline\")` (FairMOT Kalman gate on C_App, no AMC/MTC); +AMC = "
    "`preset(\"amot\", mtc=False)` (gate off, as in AMOT); +MTC = `preset(\"baseline\", mtc=True)`; "
    "AMOT = `preset(\"amot\")`. Direction rows are `preset(\"amot\", mtc=False, amc_direction=...)`.",
]


def finish(args: argparse.Namespace, seqs: list[common.BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    return common.finish_benchmark(NAME, "Ablation: components and AMC directions", args, seqs,
                                   specs(args), runs, det, detector, tables(), NOTES)


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv)


if __name__ == "__main__":
    main()
