"""``amot track``: track objects in videos, image folders, MOTChallenge / VisDrone sequences."""
from __future__ import annotations

import os
from pathlib import Path

import click

from amot_cli.errors import AmotError


class Interrupted(AmotError):
    """Stopped by Ctrl-C, SIGTERM or SIGHUP: exit status 128 + the signal number."""

    def __init__(self, message: str) -> None:
        from amot_cli.signals import exit_code

        super().__init__(message)
        self.exit_code = exit_code()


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


def _ray_runner(address: str, workers: int, live: bool, jsonl: str | None):
    """The Ray runner, connected (a one-line error if Ray or the cluster is missing)."""
    if workers > 1:
        raise AmotError("--workers and --ray exclude each other: Ray runs one task per sequence on the cluster")
    if live or jsonl:
        raise AmotError("live sources and --jsonl follow frames as they are tracked; run them without --ray")
    from amot_cli.runners.ray_runner import RayRunner

    runner = RayRunner(address)
    runner.connect()
    return runner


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
@click.option("--preset", type=click.Choice(["amot", "baseline", "fairmot"]), default="amot",
              show_default=True, help="amot: the paper's tracker; baseline: its baseline row; "
              "fairmot: the baseline with FairMOT's own association rules.")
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
@click.option("--ray", "ray_address", is_flag=False, flag_value="auto", default=None, metavar="[auto|ADDRESS]",
              help="Run one Ray task per sequence on an existing Ray cluster (needs amot[ray]); "
                   "give the value or put --ray last.")
@click.option("--jsonl", type=click.Path(dir_okay=False, allow_dash=True), default=None,
              help="Write one JSON object per tracked frame to this file ('-': standard output).")
@click.option("--reconnect", type=click.IntRange(0), default=0, show_default=True,
              help="Live sources: reopen a dropped stream up to N times, with back-off.")
def track(sources, out_dir, model, conf, input_size, classes, tracker_config, preset, no_amc, no_mtc,
          frame_stride, max_frames, providers, threads, workers, fmt, save_video, do_eval, overwrite, resume,
          quiet, ray_address, jsonl, reconnect) -> None:
    """Track objects in SOURCES: video files, image folders, MOTChallenge or VisDrone sequences,
    folders / glob patterns of any of these (batch), live streams (rtsp://, http(s)://, udp://,
    tcp://, ...) and cameras (/dev/videoN, camera:N)."""
    from amot_cli.batch import DetectorSpec, ensure_writable, latest_run_dir, next_run_dir, run_batch
    from amot_cli.detect.onnx_model import parse_hw
    from amot_cli.io.frame_sink import open_jsonl
    from amot_cli.io.sources import discover_sources
    from amot_cli.io.streams import StreamOptions, split_inputs, unique_stream_names
    from amot_cli.pipeline import TrackOptions, effective_config

    to_stderr = jsonl == "-"  # standard output carries the JSON lines
    echo = (lambda *a, **k: None) if quiet else (lambda *a, **k: click.echo(*a, err=to_stderr, **k))
    config = _tracker_config(tracker_config, preset, no_amc, no_mtc, conf)
    cores = os.cpu_count() or 1
    spec = DetectorSpec(model=model, providers=providers.split(",") if providers else None,
                        threads=threads or (1 if ray_address else max(1, cores // workers)),
                        input_hw=parse_hw(input_size) if input_size else None,
                        class_names=[c.strip() for c in classes.split(",")] if classes else None)
    detector = spec.build()
    motion_only = effective_config(config, detector)
    if motion_only is not config:
        click.echo(f"amot: note: {detector.path.name} carries no appearance map (no 'id' output): "
                   "tracking motion-only (IoU association; AMC, MTC and the appearance cost off)",
                   err=True)
        config = motion_only
    streams, paths, failures = split_inputs(list(sources), StreamOptions(reconnect=reconnect))
    found, more = discover_sources(paths) if paths else ([], [])
    failures += more
    unique_stream_names(streams, {s.name for s in found})
    found += streams
    runner = _ray_runner(ray_address, workers, bool(streams), jsonl) if ray_address else None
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
    if jsonl and jsonl != "-":
        open_jsonl(jsonl, truncate=True).close()  # the file starts empty; sequences append to it
    opts = TrackOptions(save_video=save_video, fmt=fmt, frame_stride=frame_stride, max_frames=max_frames,
                        jsonl=jsonl)
    echo(f"tracking {len(found)} source(s) with {detector.path.name} "
         f"({detector.input_hw[0]}x{detector.input_hw[1]}) -> {out}")
    batch = run_batch(found, spec, detector, config, out, opts, workers=workers, resume=resume,
                      quiet=quiet, echo=echo, runner=runner)
    if do_eval and batch.results:
        _evaluate(batch.results, found, click.echo)
    attempted = len(found) + len(failures)
    failures = failures + batch.failures
    if batch.interrupted:
        from amot_cli.signals import signal_name

        raise Interrupted(f"interrupted ({signal_name()}): {len(batch.results)} sequence(s) complete in {out}"
                          + ("" if streams and len(found) == 1 else "; rerun with --resume to continue"))
    if failures:
        for src, reason in failures:
            click.echo(f"amot: failed: {src}: {reason}", err=True)
        raise AmotError(f"{len(failures)} of {attempted} source(s) failed; the others' results are in {out}")
    echo(f"done: {len(batch.results)} sequence(s) tracked, {len(batch.skipped)} skipped -> {out}")
