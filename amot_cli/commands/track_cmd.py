"""``amot track``: track objects in videos, image folders, MOTChallenge / VisDrone sequences."""
from __future__ import annotations

import os
from pathlib import Path

import click

from amot_cli.errors import AmotError


class Interrupted(AmotError):
    exit_code = 130


def _tracker_config(config_file: str | None, preset: str, no_amc: bool, no_mtc: bool, conf: float | None):
    from amot_cli.tracking.config import TrackerConfig

    cfg = TrackerConfig.from_yaml(config_file) if config_file else TrackerConfig.preset(preset)
    overrides = cfg.to_dict()
    if config_file and preset != "amot":
        raise AmotError("give either --preset or --tracker-config (a config file may say 'preset: NAME')")
    if no_amc:
        overrides["amc"] = False
    if no_mtc:
        overrides["mtc"] = False
    if conf is not None:
        overrides["high_thresh"] = overrides["new_track_thresh"] = conf
    return TrackerConfig.from_dict(overrides)


def _evaluate(results, sources, echo) -> None:
    """Print the ``amot eval`` tables for the sequences that have ground truth."""
    import numpy as np

    from amot_cli.io.mot_text import read_mot, read_visdrone
    from amot_cli.metrics import evaluate_tables, format_table

    by_name = {s.name: s for s in sources}
    groups: dict[str, dict] = {}
    for res in results:
        src = by_name.get(res.name)
        if src is None or src.gt_path is None or res.rows is None:
            continue
        gt = (read_visdrone if src.gt_format == "visdrone" else read_mot)(src.gt_path)
        gt = gt.select(np.isin(gt.frames, np.asarray(res.tracked_frames)))
        n = src.num_frames or max(res.tracked_frames)
        groups.setdefault(src.gt_format or "mot", {})[res.name] = (gt, res.rows, n)
    if not groups:
        echo("--eval: no ground truth found for these sources")
    for fmt, tables in groups.items():
        echo(format_table(evaluate_tables(tables, fmt=fmt)))


@click.command("track")
@click.argument("sources", nargs=-1, required=True)
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default: runs/track/exp, or the next free expN).")
@click.option("--model", type=click.Path(dir_okay=False), default=None,
              help="Contract ONNX model (default: the bundled amot-synth-s int8 model).")
@click.option("--conf", type=click.FloatRange(0, 1), default=None,
              help="Detection score for the high-confidence stage and new tracks (default 0.4).")
@click.option("--input-size", default=None, help="Network input HEIGHTxWIDTH (default: the model's).")
@click.option("--classes", default=None,
              help="Comma-separated classes to track: VisDrone names as the outputs report them "
                   "(pedestrian, car, van, truck, bus, motor, ...) or the model's own class names "
                   "(amot info lists both; default: every class that maps to a VisDrone id).")
@click.option("--tracker-config", type=click.Path(dir_okay=False), default=None, help="Tracker YAML file.")
@click.option("--preset", type=click.Choice(["amot", "baseline"]), default="amot", show_default=True)
@click.option("--no-amc", is_flag=True, help="Disable the appearance-motion consistency matrix.")
@click.option("--no-mtc", is_flag=True, help="Disable motion-aware track continuation.")
@click.option("--frame-stride", type=click.IntRange(1), default=1, show_default=True,
              help="Track every N-th frame (large inter-frame displacements).")
@click.option("--max-frames", type=click.IntRange(1), default=None, help="Stop after N tracked frames.")
@click.option("--providers", default=None, help="onnxruntime providers, e.g. cuda,cpu (default cpu).")
@click.option("--threads", type=click.IntRange(1), default=None, help="onnxruntime threads (default: all cores).")
@click.option("--workers", type=click.IntRange(1), default=1, show_default=True,
              help="Sequences tracked in parallel (processes).")
@click.option("--format", "fmt", type=click.Choice(["mot", "visdrone"]), default="mot", show_default=True,
              help="Result text format of <seq>.txt.")
@click.option("--save-video/--no-save-video", default=True, show_default=True,
              help="Write the annotated H.264 <seq>.mp4.")
@click.option("--eval", "do_eval", is_flag=True, help="Evaluate against ground truth when present.")
@click.option("--overwrite", is_flag=True, help="Write into an existing output folder.")
@click.option("--resume", is_flag=True, help="Skip sequences already complete in the output folder.")
@click.option("--quiet", is_flag=True, help="No progress output (CI).")
def track(sources, out_dir, model, conf, input_size, classes, tracker_config, preset, no_amc, no_mtc,
          frame_stride, max_frames, providers, threads, workers, fmt, save_video, do_eval, overwrite, resume,
          quiet) -> None:
    """Track objects in SOURCES: video files, image folders, MOTChallenge or VisDrone sequences,
    or folders / glob patterns of any of these (batch)."""
    from amot_cli.batch import DetectorSpec, ensure_writable, latest_run_dir, next_run_dir, run_batch
    from amot_cli.detect.onnx_model import parse_hw
    from amot_cli.io.sources import discover_sources
    from amot_cli.pipeline import TrackOptions, effective_config

    echo = (lambda *a, **k: None) if quiet else click.echo
    config = _tracker_config(tracker_config, preset, no_amc, no_mtc, conf)
    cores = os.cpu_count() or 1
    spec = DetectorSpec(model=model, providers=providers.split(",") if providers else None,
                        threads=threads or max(1, cores // workers),
                        input_hw=parse_hw(input_size) if input_size else None,
                        class_names=[c.strip() for c in classes.split(",")] if classes else None)
    detector = spec.build()
    motion_only = effective_config(config, detector)
    if motion_only is not config:
        click.echo(f"amot: note: {detector.path.name} carries no appearance map (no 'id' output): "
                   "tracking motion-only (IoU association; AMC, MTC and the appearance cost off)",
                   err=True)
        config = motion_only
    found, failures = discover_sources(list(sources))
    if not found and failures:
        if len(failures) == 1:
            raise AmotError(failures[0][1])
        raise AmotError("no usable source: " + "; ".join(f"{s}: {r}" for s, r in failures))
    root = Path("runs") / "track"
    if out_dir is not None:
        out = Path(out_dir)
        if out.exists() and any(out.iterdir()) and not (overwrite or resume):
            raise AmotError(f"output folder {out} is not empty (use --overwrite or --resume)")
    elif resume:
        out = latest_run_dir(root) or next_run_dir(root)
    else:
        out = next_run_dir(root)
    ensure_writable(out)
    opts = TrackOptions(save_video=save_video, fmt=fmt, frame_stride=frame_stride, max_frames=max_frames)
    echo(f"tracking {len(found)} source(s) with {detector.path.name} "
         f"({detector.input_hw[0]}x{detector.input_hw[1]}) -> {out}")
    batch = run_batch(found, spec, detector, config, out, opts, workers=workers, resume=resume,
                      quiet=quiet, echo=echo)
    if do_eval and batch.results:
        _evaluate(batch.results, found, click.echo)
    attempted = len(found) + len(failures)
    failures = failures + batch.failures
    if batch.interrupted:
        raise Interrupted(f"interrupted: {len(batch.results)} sequence(s) complete in {out}; "
                          "rerun with --resume to continue")
    if failures:
        for src, reason in failures:
            click.echo(f"amot: failed: {src}: {reason}", err=True)
        raise AmotError(f"{len(failures)} of {attempted} source(s) failed; the others' results are in {out}")
    echo(f"done: {len(batch.results)} sequence(s) tracked, {len(batch.skipped)} skipped -> {out}")
