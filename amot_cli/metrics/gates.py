"""CI gates on evaluation results: ``--min HOTA=60 --min IDF1=70 --max IDs=50``.

A gate names a column of the ``amot eval`` table (case-insensitive) and a bound in the
table's units: percentages for HOTA, DetA, AssA, MOTA, MOTP, IDF1, IDP, IDR, counts for MT,
ML, FP, FN, IDs, Frag. Gates apply to the overall row (COMBINED over sequences and classes).
A result that falls short raises :class:`GateFailed` (exit code 1, distinct from the 2 of bad
input) naming every metric that did.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

from amot_cli.errors import AmotError
from amot_cli.metrics.table import COLUMNS

_BY_NAME = {name.lower(): (name, key, pct) for name, key, pct in COLUMNS}


class GateFailed(AmotError):
    """Evaluation finished but a ``--min`` / ``--max`` gate was not met."""

    exit_code = 1


@dataclass(frozen=True)
class Gate:
    """``metric`` (table header) must be >= (``kind`` "min") or <= ("max") ``bound``."""

    metric: str
    key: str          # TrackEval field name in the metrics dict
    percent: bool     # bound and table value are percentages (the dict holds fractions)
    kind: str         # "min" | "max"
    bound: float

    def value(self, metrics: dict[str, Any]) -> float:
        """The metric in the table's units (percent or count)."""
        v = float(metrics[self.key])
        return 100.0 * v if self.percent else v

    def holds(self, metrics: dict[str, Any]) -> bool:
        v = self.value(metrics)
        if math.isnan(v):
            return False
        return v >= self.bound if self.kind == "min" else v <= self.bound

    def describe(self, metrics: dict[str, Any]) -> str:
        v = self.value(metrics)
        shown = f"{v:.3f}" if self.percent else f"{v:g}"
        return f"{self.metric} {shown} {'<' if self.kind == 'min' else '>'} {self.bound:g} (--{self.kind})"

    def to_dict(self, metrics: dict[str, Any]) -> dict[str, Any]:
        return {"metric": self.metric, "kind": self.kind, "bound": self.bound,
                "value": round(self.value(metrics), 6), "passed": self.holds(metrics)}


def parse_gates(mins: Iterable[str] = (), maxs: Iterable[str] = ()) -> list[Gate]:
    """``["HOTA=60"]``, ``["IDs=50"]`` -> gates; a one-line AmotError for a bad one."""
    gates = []
    for kind, texts in (("min", mins), ("max", maxs)):
        for text in texts:
            name, sep, bound = str(text).partition("=")
            if not sep:
                raise AmotError(f"--{kind} {text!r}: expected METRIC=VALUE, such as HOTA=60")
            entry = _BY_NAME.get(name.strip().lower())
            if entry is None:
                raise AmotError(f"--{kind} {text}: unknown metric {name.strip()!r} (one of "
                                f"{', '.join(n for n, _, _ in COLUMNS)})")
            try:
                value = float(bound)
            except ValueError:
                raise AmotError(f"--{kind} {text}: {bound.strip()!r} is not a number") from None
            if not math.isfinite(value):
                raise AmotError(f"--{kind} {text}: the bound must be a finite number")
            gates.append(Gate(entry[0], entry[1], entry[2], kind, value))
    return gates


def check_gates(gates: list[Gate], metrics: dict[str, Any], label: str = "") -> list[str]:
    """Descriptions of the gates ``metrics`` fails (empty: all passed)."""
    prefix = f"{label}: " if label else ""
    return [prefix + g.describe(metrics) for g in gates if not g.holds(metrics)]


def enforce(gates: list[Gate], failures: list[str]) -> None:
    """Raise :class:`GateFailed` (one line) when any gate failed."""
    if failures:
        raise GateFailed("gates failed: " + "; ".join(failures))
