"""Hyper-parameter sweeps of the full AMOT tracker (``preset("amot")``), as in the paper's
supplementary: the AMC scale sigma = 1..10, the MTC threshold lambda (image px) and the
three unified-cost forms C_uni(1..3).

    python benchmarks/sweeps.py [--model M] [--frames 80] [--num-seqs 10]

Each row changes one field of ``preset("amot")`` (sigma 5, lambda 3, form 1 are the defaults
and share one tracker). Writes benchmarks/results/sweeps.json and sweeps.md.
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

NAME = "sweeps"
SIGMAS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10)
LAMBDAS = (1, 2, 3, 4, 6, 8, 10, 15, 20, 40)
FORMS = (1, 2, 3)
FORM_TEXT = {1: "1 − (1 − C_AMC·C_IOU)(1 − C_App)", 2: "1 − (1 − C_IOU)(1 − C_AMC·C_App)",
             3: "1 − (1 − C_AMC·C_IOU)(1 − C_AMC·C_App)"}
SWEEP_COLUMNS = ("HOTA", "AssA", "IDF1", "MOTA", "MT", "ML", "CLR_FP", "CLR_FN", "IDSW")


def _name(field: str, value: float) -> str:
    return "amot" if TrackerConfig().to_dict()[field] == value else f"amot_{field}_{value:g}"


def specs(args: argparse.Namespace) -> list[TrackerSpec]:
    P = TrackerConfig.preset
    out = [TrackerSpec(_name("sigma", s), P("amot", sigma=float(s)), label=f"σ = {s}") for s in SIGMAS]
    out += [TrackerSpec(_name("mtc_lambda_px", v), P("amot", mtc_lambda_px=float(v)), label=f"λ = {v}")
            for v in LAMBDAS]
    out += [TrackerSpec(_name("cost_form", f), P("amot", cost_form=f), label=f"C_uni({f})") for f in FORMS]
    seen: dict[str, TrackerSpec] = {}
    for s in out:   # the default value of each sweep is the same tracker ("amot")
        seen.setdefault(s.name, s)
    return list(seen.values())


def tables() -> list[Table]:
    sig = [(f"σ = {s}", _name("sigma", s)) for s in SIGMAS]
    lam = [(f"λ = {v}", _name("mtc_lambda_px", v)) for v in LAMBDAS]
    forms = [(f"C_uni({f}) = {FORM_TEXT[f]}", _name("cost_form", f)) for f in FORMS]
    return [Table("Scale factor σ of C_AMC (λ = 3, form 1) — combined", sig, SWEEP_COLUMNS, ("combined",)),
            Table("σ — per split", sig, ("IDF1", "MOTA", "IDSW"), ("uav", "hard"), False),
            Table("MTC threshold λ in image px (σ = 5, form 1) — combined", lam, SWEEP_COLUMNS, ("combined",)),
            Table("λ — per split", lam, ("IDF1", "MOTA", "IDSW"), ("uav", "hard"), False),
            *common.split_tables("Unified cost form (σ = 5, λ = 3)", forms)]


def finish(args: argparse.Namespace, seqs: list[common.BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    notes = ["All rows are `preset(\"amot\", <field>=value)`; the defaults σ = 5, λ = 3, form 1 "
             "are one and the same tracker."]
    return common.finish_benchmark(NAME, "Sweeps: σ, λ and C_uni forms", args, seqs, specs(args), runs,
                                   det, detector, tables(), notes)


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv)


if __name__ == "__main__":
    main()
