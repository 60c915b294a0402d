"""``amot track``: track objects in videos, image folders, MOTChallenge / VisDrone sequences."""
from __future__ import annotations

import os
from pathlib import Path

import click

from amot_cli.errors import AmotError
from amot_cli.io.video_writer import X264_PRESETS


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
        # the low stage takes scores in [low, conf): a conf below the low threshold lowers it too
        overrides["low_thresh"] = min(overrides["low_thresh"], conf)
    return TrackerConfig.from_dict(overrides)


def _evaluate(results, sources, written_fmt: str, gates, echo) -> tuple[dict, list[str]]:
    """Evaluate what was written: each tracked sequence's result file, read back, against its
    ground truth on the frames that were tracked (with every frame tracked, the numbers
    ``amot eval GT <seq>.txt`` gives; with --max-frames or --frame-stride, the untracked
    frames are left out rather than counted as misses). Prints the tables; returns (summary.json's ``evaluation``, failed gate lines)."""
    import numpy as np

    from amot_cli.io.mot_text import read_mot, read_visdrone
    from amot_cli.metrics import evaluate_tables, format_table
    from amot_cli.metrics.gates import check_gates

    by_name = {s.name: s for s in sources}
    groups: dict[str, dict] = {}
    files: dict[str, dict] = {}
    for res in results:
        src = by_name.get(res.name)
        if src is None or src.gt_path is None or not res.outputs:
            continue
        gt = (read_visdrone if src.gt_format == "visdrone" else read_mot)(src.gt_path)
        gt = gt.select(np.isin(gt.frames, np.asarray(res.tracked_frames)))
        written = Path(res.outputs[0])
        if written.is_file():
            pred = (read_visdrone if written_fmt == "visdrone" else read_mot)(written)
        elif res.rows is not None:       # written elsewhere (a Ray worker's node): its rows
            pred = res.rows
        else:
            continue
        n = src.num_frames or max(res.tracked_frames)
        fmt = src.gt_format or "mot"
        groups.setdefault(fmt, {})[res.name] = (gt, pred, n)
        files.setdefault(fmt, {})[res.name] = (str(src.gt_path), res.outputs[0])
    if not groups:
        if gates:
            raise AmotError("--min/--max: no ground truth found for these sources")
        echo("--eval: no ground truth found for these sources")
        return {}, []
    evaluation: dict = {}
    failed: list[str] = []
    for fmt, tables in groups.items():
        report = evaluate_tables(tables, fmt=fmt, sources=files[fmt])
        echo(f"format: {report.fmt}  classes: {', '.join(report.classes)}")
        echo(format_table(report))
        entry = report.to_dict()
        if gates:
            entry["gates"] = [g.to_dict(report.overall) for g in gates]
            failed += check_gates(gates, report.overall, label=fmt if len(groups) > 1 else "")
        evaluation[fmt] = entry
    return evaluation, failed


def _finish_message(failures: list[tuple[str, str]], attempted: int, partial: int, out: Path) -> str:
    """The last line of a batch with failures (one line; the failures are listed above it)."""
    if attempted == 1:
        src, reason = failures[0]
        return f"{src}: {reason}" + (f" (the frames before it are tracked in {out})" if partial else "")
    if len(failures) == attempted:
        kept = f"; partial results of {partial} in {out}" if partial else ""
        return f"all {attempted} sources failed{kept}"
    return f"{len(failures)} of {attempted} sources failed; the other results are in {out}"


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
@click.option("--model", default=None,
              help="Contract ONNX model file, or a bundled model name (coco, the default: the "
                   "COCO NanoDet int8 model for real footage; synth: amot-synth-s int8; synth-fp32).")
@click.option("--conf", type=click.FloatRange(0, 1), default=None,
              help="Detection score for the high-confidence stage and new tracks (default 0.4); "
                   "below the low stage's threshold (0.2) it lowers that too.")
@click.option("--input-size", default=None,
              help="Network input WIDTHxHEIGHT, e.g. 672x384 (default: the model's).")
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
@click.option("--x264-preset", type=click.Choice(X264_PRESETS), default="veryfast", show_default=True,
              help="Encoder speed of the annotated video: on 2 cores veryfast costs about 15 ms "
                   "of CPU per 1280x720 frame, ultrafast half that for files ~2.5x larger.")
@click.option("--eval", "do_eval", is_flag=True,
              help="Evaluate the written results against ground truth when present (metrics "
                   "also in summary.json).")
@click.option("--min", "mins", multiple=True, metavar="METRIC=VALUE",
              help="With --eval (implied): fail (exit 1) unless the overall METRIC >= VALUE, "
                   "e.g. --min HOTA=60 --min IDF1=70. Repeatable.")
@click.option("--max", "maxs", multiple=True, metavar="METRIC=VALUE",
              help="Like --min, an upper bound, e.g. --max IDs=50.")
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
          frame_stride, max_frames, providers, threads, workers, fmt, save_video, x264_preset, do_eval, mins, maxs,
          overwrite, resume, quiet, ray_address, jsonl, reconnect) -> None:
    """Track objects in SOURCES: video files, image folders, MOTChallenge or VisDrone sequences,
    folders / glob patterns of any of these (batch), live streams (rtsp://, http(s)://, udp://,
    tcp://, ...) and cameras (/dev/videoN, camera:N)."""
    from amot_cli.batch import (DetectorSpec, ensure_writable, failure_reason, latest_run_dir,
                                next_run_dir, run_batch)
    from amot_cli.detect.onnx_model import parse_input_size
    from amot_cli.io.frame_sink import open_jsonl
    from amot_cli.io.discover import discover_sources
    from amot_cli.io.streams import StreamOptions, split_inputs, unique_stream_names
    from amot_cli.metrics.gates import enforce, parse_gates
    from amot_cli.pipeline import TrackOptions, effective_config
    from amot_cli.sizes import format_wh

    to_stderr = jsonl == "-"  # standard output carries the JSON lines
    echo = (lambda *a, **k: None) if quiet else (lambda *a, **k: click.echo(*a, err=to_stderr, **k))
    gates = parse_gates(mins, maxs)
    do_eval = do_eval or bool(gates)
    config = _tracker_config(tracker_config, preset, no_amc, no_mtc, conf)
    cores = os.cpu_count() or 1
    spec = DetectorSpec(model=model, providers=providers.split(",") if providers else None,
                        threads=threads or (1 if ray_address else max(1, cores // workers)),
                        input_hw=parse_input_size(input_size) if input_size else None,
                        class_names=[c.strip() for c in classes.split(",")] if classes else None)
    detector = spec.build()
    if input_size:
        parse_input_size(input_size, detector.meta.input_hw)   # portrait for a landscape model?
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
        raise AmotError("no usable source: " + "; ".join(f"{s}: {failure_reason(s, None, r)}"
                                                         for s, r in failures))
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
    opts = TrackOptions(save_video=save_video, x264_preset=x264_preset, fmt=fmt, frame_stride=frame_stride, max_frames=max_frames,
                        jsonl=jsonl)
    attempted = len(found) + len(failures)
    not_opened = f" ({len(failures)} could not be opened)" if failures else ""
    echo(f"tracking {attempted} source(s){not_opened} with {detector.path.name} "
         f"({format_wh(detector.input_hw)}) -> {out}")
    batch = run_batch(found, spec, detector, config, out, opts, workers=workers, resume=resume,
                      quiet=quiet, echo=echo, runner=runner, unopened=failures)
    failed_gates: list[str] = []
    if do_eval and batch.results:
        evaluation, failed_gates = _evaluate(batch.results, found, fmt, gates,
                                             lambda *a: click.echo(*a, err=to_stderr))
        if evaluation and batch.summary is not None:
            batch.summary.record_evaluation(evaluation)
    if batch.interrupted:
        from amot_cli.signals import signal_name

        raise Interrupted(f"interrupted ({signal_name()}): {len(batch.results)} sequence(s) complete in {out}"
                          + ("" if streams and len(found) == 1 else "; rerun with --resume to continue"))
    if batch.failures:
        partial = sum(r.status == "partial" for r in batch.results)
        if attempted > 1:
            for src, reason in batch.failures:
                click.echo(f"amot: failed: {src}: {reason}", err=True)
        if failed_gates:
            click.echo("amot: gates: " + "; ".join(failed_gates), err=True)
        raise AmotError(_finish_message(batch.failures, attempted, partial, out))
    enforce(gates, failed_gates)
    echo(f"done: {len(batch.results)} sequence(s) tracked, {len(batch.skipped)} skipped -> {out}")
