"""Plain-text tables of an :class:`~amot_cli.metrics.evaluate.EvalReport`.

Percent values are printed with 3 decimals (TrackEval's numbers x 100), counts as integers.
"""
from __future__ import annotations

from typing import Any

from amot_cli.metrics.evaluate import COMBINED, EvalReport

# (header, TrackEval field, is a percentage)
COLUMNS: tuple[tuple[str, str, bool], ...] = (
    ("HOTA", "HOTA", True), ("DetA", "DetA", True), ("AssA", "AssA", True),
    ("MOTA", "MOTA", True), ("MOTP", "MOTP", True), ("IDF1", "IDF1", True),
    ("IDP", "IDP", True), ("IDR", "IDR", True), ("MT", "MT", False), ("ML", "ML", False),
    ("FP", "CLR_FP", False), ("FN", "CLR_FN", False), ("IDs", "IDSW", False),
    ("Frag", "Frag", False),
)


def _cell(value: Any, percent: bool) -> str:
    return f"{100.0 * value:.3f}" if percent else str(int(value))


def _render(title: str, rows: list[tuple[str, dict[str, Any]]]) -> str:
    header = [title] + [name for name, _, _ in COLUMNS]
    body = [[label] + [_cell(m[key], pct) for _, key, pct in COLUMNS] for label, m in rows]
    widths = [max(len(r[i]) for r in [header] + body) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in
                       enumerate(zip(r, widths))) for r in [header] + body]
    return "\n".join(lines)


def format_table(report: EvalReport) -> str:
    """One row per sequence plus COMBINED; for several classes also a per-class table."""
    main = report.main_row
    seq_rows = [(seq, rows[main]) for seq, rows in report.sequences.items()]
    seq_rows.append((COMBINED, report.overall))
    title = "sequence" if len(report.classes) == 1 else "sequence (all classes)"
    parts = [_render(title, seq_rows)]
    if len(report.classes) > 1:
        parts.append(_render("class", list(report.combined.items())))
    return "\n\n".join(parts)
