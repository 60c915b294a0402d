"""``amot eval GT PRED``: HOTA, CLEAR and Identity metrics, identical to TrackEval's."""
from __future__ import annotations

import click

from amot_cli.metrics.preprocess import FORMATS


@click.command("eval")
@click.argument("gt", type=click.Path(exists=True, path_type=str))
@click.argument("pred", type=click.Path(exists=True, path_type=str))
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="Evaluation rules: mot (MOTChallenge, class-agnostic; default), mot17 "
                   "(MOT17 preprocessing), visdrone (ignored regions, five classes; the "
                   "default for a VisDrone root with annotations/).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=str),
              default=None, help="Also write every number (fractions, TrackEval names) here.")
@click.option("--min", "mins", multiple=True, metavar="METRIC=VALUE",
              help="Fail (exit 1) unless the overall METRIC >= VALUE, e.g. --min HOTA=60 "
                   "(percent for HOTA/MOTA/IDF1..., counts for MT/FP/IDs...). Repeatable.")
@click.option("--max", "maxs", multiple=True, metavar="METRIC=VALUE",
              help="Fail (exit 1) unless the overall METRIC <= VALUE, e.g. --max IDs=50.")
def eval_cmd(gt: str, pred: str, fmt: str | None, json_path: str | None, mins: tuple[str, ...],
             maxs: tuple[str, ...]) -> None:
    """Evaluate tracking results PRED against ground truth GT.

    GT: a gt.txt file (or a clip's clip.gt.txt), a MOTChallenge sequence folder or benchmark
    root, or a VisDrone root (annotations/<seq>.txt). PRED: a result file or a folder of
    <seq>.txt files. With --min / --max it is a CI gate: exit code 1 names what fell short.
    """
    from amot_cli.metrics import evaluate, format_table
    from amot_cli.metrics.gates import check_gates, enforce, parse_gates

    gates = parse_gates(mins, maxs)
    report = evaluate(gt, pred, fmt)
    for warning in report.warnings:
        click.echo(f"amot: warning: {warning}", err=True)
    click.echo(f"format: {report.fmt}  classes: {', '.join(report.classes)}")
    click.echo(format_table(report))
    if json_path:
        report.write_json(json_path)
        click.echo(f"wrote {json_path}")
    if gates:
        failed = check_gates(gates, report.overall)
        click.echo("gates: " + ("passed" if not failed else f"{len(failed)} of {len(gates)} failed"))
        enforce(gates, failed)
