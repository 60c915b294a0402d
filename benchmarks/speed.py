"""End-to-end speed of ``amot track`` on a 1280x720 video against the network alone: per-stage
ms, end-to-end FPS and their ratio, for the fp32 and int8 models at two input sizes, with
and without the annotated video output.

    python benchmarks/speed.py [--models models/amot-synth-s.onnx models/amot-synth-s-int8.onnx]
        [--sizes default 1088x608] [--frames 120] [--repeats 3] [--video FILE.mp4]

Runs :func:`amot_cli.pipeline.track_sequence` (the code behind ``amot track``: decode thread,
network thread, head decoding + tracker on the main thread, draw + H.264 encode thread) with
``preset("amot")`` on a synthetic ``uav`` video (``amot synth --video``, seed 4000) or on
``--video``. In the same run, interleaved with the tracking runs, the **network alone**: the
same detector (same threads) on the same frames' input tensors, one ``session.run`` after the
other; ``ratio`` = end-to-end FPS / network-alone FPS (the frame loop's cost beyond the
network), ``ratio_in_run`` = end-to-end FPS / the FPS of the pipeline's own network stage.
``cpu_ms_per_frame`` is this process's CPU time per frame end to end, ``network_alone_cpu_ms``
that of one network run (onnxruntime's thread pool included): on C cores the frame loop can
never beat (CPU ms per frame) / C, whatever the overlap. Per-stage times are the pipeline's
own mean ms per frame (``decode`` and ``draw``/``encode``
overlap the other threads; ``encode`` is the time to hand a frame to the ffmpeg process,
which encodes in parallel); ``association`` steps are ``Tracker.last_timings``. Every number
is the median over ``--repeats`` runs after one warm-up frame. Sizes are WIDTHxHEIGHT.
The association time against the number of tracks is ``benchmarks/bench_association.py``.
Writes benchmarks/results/speed.json and speed.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import os  # noqa: E402
import time  # noqa: E402

from amot_cli.detect.onnx_model import OnnxDetector, parse_input_size  # noqa: E402
from amot_cli.io.sources import open_video  # noqa: E402
from amot_cli.pipeline import TrackOptions, track_sequence  # noqa: E402
from amot_cli.synth import RENDER_VERSION  # noqa: E402
from amot_cli.synth.writer import write_sequences  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from amot_cli.tracking.tracker import STEPS  # noqa: E402
from benchmarks import common  # noqa: E402

NAME = "speed"
TARGETS = {False: 25.0, True: 15.0}   # FPS: int8 default model, 1280x720, without / with video
STAGES = ("decode", "preprocess", "network", "decode_heads", "association", "draw", "encode")


def make_video(data_dir: Path, frames: int) -> Path:
    """The 1280x720 ``uav`` test video (written once per frame count and renderer version)."""
    root = data_dir / f"speed-{frames}-r{RENDER_VERSION}"
    written = sorted(root.glob("*.mp4"))
    if not written:
        written = [w.video for w in write_sequences(root, 1, frames, 4000, "uav", video=True,
                                                    overwrite=True) if w.video]
    return written[0]


def network_alone_ms(detector: OnnxDetector, tensors: list) -> tuple[float, float]:
    """(median wall ms, mean process-CPU ms) of one ``session.run`` over the given input
    tensors, one after the other (CPU: every thread of the process, onnxruntime's pool too)."""
    times = []
    c0 = time.process_time()
    for tensor in tensors:
        t0 = time.perf_counter()
        detector.run(tensor)
        times.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(times), 1000.0 * (time.process_time() - c0) / len(tensors)


def measure(model: Path, input_hw: tuple[int, int], video: Path, save_video: bool, repeats: int,
            threads: int | None, decode_threads: int | None = None) -> dict[str, Any]:
    """Median FPS, stage ms and network-alone ms over ``repeats`` interleaved runs
    (decode_threads: FFmpeg decoder threads, None: the source's default)."""
    detector = OnnxDetector(model, threads=threads, input_hw=input_hw)
    src = dataclasses.replace(open_video(video), decode_threads=decode_threads)
    tensors = [detector.preprocess(img)[0] for _, img in src.frames()]
    detector.run(tensors[0])                              # session warm-up
    runs, alone, alone_cpu, cpu, outputs = [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            wall_ms, cpu_ms = network_alone_ms(detector, tensors)
            alone.append(wall_ms)
            alone_cpu.append(cpu_ms)
            c0 = time.process_time()
            res = track_sequence(src, detector, TrackerConfig.preset("amot"), Path(tmp),
                                 TrackOptions(save_video=save_video))
            cpu.append(1000.0 * (time.process_time() - c0) / max(res.frames, 1))
            runs.append(res.to_dict())
            outputs.append(Path(res.outputs[0]).read_bytes())
    med = statistics.median
    fps = med(r["fps_end_to_end"] for r in runs)
    net_ms = med(alone)
    stage_net = med(r["stage_ms"]["network"] for r in runs)
    return {"model": model.name, "model_path": str(model), "source": detector.meta.source, "input_hw": list(input_hw),
            "save_video": save_video, "decode_threads": src.video_decode_threads(),
            "frames": runs[0]["frames"], "repeats": repeats,
            "fps_end_to_end": round(fps, 2),
            "fps_all_runs": [r["fps_end_to_end"] for r in runs],
            "network_alone_ms": round(net_ms, 2), "network_alone_all_runs": [round(v, 2) for v in alone],
            "fps_network_alone": round(1000.0 / net_ms, 2),
            "ratio": round(fps * net_ms / 1000.0, 3),
            # process CPU per frame (this process only; the ffmpeg encoder is another one)
            "cpu_ms_per_frame": round(med(cpu), 2), "network_alone_cpu_ms": round(med(alone_cpu), 2),
            "ratio_in_run": round(fps * stage_net / 1000.0, 3),
            "identical_outputs_across_runs": all(o == outputs[0] for o in outputs),
            "stage_ms": {k: round(med(r["stage_ms"][k] for r in runs), 2) for k in STAGES if k in runs[0]["stage_ms"]},
            "association_ms": {k: round(med(r["association_ms"].get(k, 0.0) for r in runs), 3) for k in STEPS},
            "tracks_per_run": runs[0]["tracks"]}


def peer_times(results_dir: Path) -> list[list[str]]:
    """Tracker ms/frame on identical detections, from frame_stride.json (stride 1)."""
    path = results_dir / "frame_stride.json"
    if not path.is_file():
        return []
    data = json.loads(path.read_text())
    rows = []
    for key in ("amot", "baseline", "bytetrack", "ocsort", "botsort"):
        r = data["results"].get(key)
        if r:
            rows.append([r["label"].rsplit(" stride", 1)[0], f"{r['tracker_ms_per_frame']:.2f}",
                         f"{r['frames_fed']}"])
    return rows


def render(payload: dict[str, Any]) -> str:
    lines = common.header_lines("Speed: end to end and per stage", payload)
    lines += [f"Video: `{payload['video']}` ({payload.get('video_desc', '1280x720, synthetic `uav`')}, "
              f"{payload['rows'][0]['frames']} frames); tracker `preset(\"amot\")`; median of {payload['rows'][0]['repeats']} runs; "
              f"onnxruntime threads {payload['threads'] or 'default'}, BLAS threads "
              f"{payload['machine']['blas_threads_env']['OPENBLAS_NUM_THREADS'] or 'default'}.", ""]
    headers = ["model", "input (WxH)", "video out", "decode threads", "FPS", "network alone FPS", "ratio",
               "ratio in run", "CPU ms/frame", "network alone CPU ms", *STAGES,
               *[f"assoc:{s}" for s in STEPS]]
    body = []
    nan = float("nan")
    # two files of one name (models/x.onnx and runs/y/x.onnx) are told apart by their paths
    labels = common.model_labels([r.get("model_path", r["model"]) for r in payload["rows"]])

    def label(r: dict[str, Any]) -> str:
        return labels[r.get("model_path", r["model"])]

    for r in payload["rows"]:
        body.append([label(r), f"{r['input_hw'][1]}x{r['input_hw'][0]}", "yes" if r["save_video"] else "no",
                     str(r.get("decode_threads", "–")), f"{r['fps_end_to_end']:.1f}", f"{r.get('fps_network_alone', nan):.1f}",
                     f"{r.get('ratio', nan):.2f}", f"{r.get('ratio_in_run', nan):.2f}",
                     f"{r.get('cpu_ms_per_frame', nan):.1f}", f"{r.get('network_alone_cpu_ms', nan):.1f}",
                     *[f"{r['stage_ms'][s]:.1f}" if s in r["stage_ms"] else "–" for s in STAGES],
                     *[f"{r['association_ms'][s]:.2f}" for s in STEPS]])
    lines += ["### End-to-end FPS and mean ms per frame per stage", "", common.markdown_table(headers, body), ""]
    lines += ["### Targets (int8 default model, default input, 1280x720)", ""]
    tgt = []
    for r in payload["rows"]:
        if "int8" in r["model"] and r["input_hw"] == payload["default_hw"]:
            goal = TARGETS[r["save_video"]]
            tgt.append([label(r), f"{'with' if r['save_video'] else 'without'} video output", f"≥ {goal:.0f}",
                        f"{r['fps_end_to_end']:.1f}", "met" if r["fps_end_to_end"] >= goal else "NOT met"])
    lines += [common.markdown_table(["model", "case", "target FPS", "measured", ""], tgt) if tgt else "(no int8 run)", ""]
    peers = peer_times(Path(payload["results_dir"]))
    lines += ["### Tracker update time on identical detections (from frame_stride.json, stride 1)", ""]
    lines += [common.markdown_table(["tracker", "ms/frame", "frames"], peers) if peers else
              "(run benchmarks/frame_stride.py first)", ""]
    lines += ["Association time against the number of tracks: [association.md](association.md) "
              "(`benchmarks/bench_association.py`).", ""]
    return "\n".join(lines)


def rerender(out_dir: str | Path) -> bool:
    """Rewrite speed.md from speed.json (e.g. after frame_stride.json changed); False if none."""
    path = Path(out_dir) / f"{NAME}.json"
    if not path.is_file():
        return False
    payload = json.loads(path.read_text())
    (Path(out_dir) / f"{NAME}.md").write_text(render(payload) + "\n")
    return True


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=[str(common.REPO / "models" / common.FP32_MODEL),
                                                    str(common.REPO / "models" / common.INT8_MODEL)])
    ap.add_argument("--sizes", nargs="+", default=["default", "1088x608"],
                    help="inputs, WIDTHxHEIGHT, or 'default' (each model's own)")
    ap.add_argument("--video", default=None, help="a video to time on (default: the synthetic one)")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--no-video-runs", action="store_true", help="skip the runs with video output")
    ap.add_argument("--decode-threads", type=int, nargs="+", default=[None],
                    help="FFmpeg decoder threads to compare (0: FFmpeg's choice; default: amot's)")
    ap.add_argument("--data-dir", default=str(common.DEFAULT_DATA_DIR))
    ap.add_argument("--out", default=str(common.RESULTS_DIR))
    common.add_blas_arg(ap)
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    video = Path(args.video) if args.video else make_video(Path(args.data_dir), args.frames)
    size = open_video(video).size
    video_desc = ((f"{size[0]}x{size[1]}, " if size else "") + ("given with --video" if args.video
                                                                 else "synthetic `uav`, seed 4000"))
    load_start = os.getloadavg()
    rows = []
    for model in map(Path, args.models):
        own = tuple(OnnxDetector(model, threads=1).meta.input_hw)
        for hw in dict.fromkeys(own if s == "default" else parse_input_size(s) for s in args.sizes):
            for save, dec in itertools.product((False,) if args.no_video_runs else (False, True),
                                               args.decode_threads):
                r = measure(model, hw, video, save, args.repeats, args.threads, dec)
                print(f"  {model.name} {hw[1]}x{hw[0]} video={save} decode threads "
                      f"{r['decode_threads']}: {r['fps_end_to_end']} FPS, network "
                      f"alone {r['fps_network_alone']} FPS, ratio {r['ratio']} (in run "
                      f"{r['ratio_in_run']}), stages {r['stage_ms']}", file=sys.stderr)
                rows.append(r)
    det = OnnxDetector(Path(args.models[-1]))
    payload = {"benchmark": NAME, "command": common.command_line(), "machine": common.machine_info(),
               "load_avg_start": load_start, "load_avg_end": os.getloadavg(),
               "model": common.model_info(det), "video": str(video), "video_desc": video_desc, "threads": args.threads,
               "default_hw": list(det.meta.input_hw), "results_dir": str(args.out), "rows": rows}
    common.write_results(args.out, NAME, payload, render(payload))


if __name__ == "__main__":
    main()
