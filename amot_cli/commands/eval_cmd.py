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
def eval_cmd(gt: str, pred: str, fmt: str | None, json_path: str | None) -> None:
    """Evaluate tracking results PRED against ground truth GT.

    GT: a gt.txt file, a MOTChallenge sequence folder or benchmark root, or a VisDrone root
    (annotations/<seq>.txt). PRED: a result file or a folder of <seq>.txt files.
    """
    from amot_cli.metrics import evaluate, format_table

    report = evaluate(gt, pred, fmt)
    for warning in report.warnings:
        click.echo(f"amot: warning: {warning}", err=True)
    click.echo(f"format: {report.fmt}  classes: {', '.join(report.classes)}")
    click.echo(format_table(report))
    if json_path:
        report.write_json(json_path)
        click.echo(f"wrote {json_path}")
