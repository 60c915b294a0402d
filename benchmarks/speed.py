"""End-to-end speed of ``amot track`` on a 1280x720 video: per-stage ms and FPS for the fp32
and int8 models at two input sizes, with and without the annotated video output.

    python benchmarks/speed.py [--models models/amot-synth-s.onnx models/amot-synth-s-int8.onnx]
        [--sizes 384x672 608x1088] [--frames 120] [--repeats 3]

Runs :func:`amot_cli.pipeline.track_sequence` (the code behind ``amot track``: decode thread,
network + tracker on the main thread, draw + H.264 encode thread) with ``preset("amot")`` on
a synthetic ``uav`` video (``amot synth --video``, seed 4000). Per-stage times are the
pipeline's own mean ms per frame (``decode`` and ``draw``/``encode`` overlap the main thread:
they run in other threads; ``encode`` is the time to hand a frame to the ffmpeg process,
which encodes in parallel); ``association`` steps are ``Tracker.last_timings``. Every number
is the median over ``--repeats`` runs after one warm-up frame. The association time against
the number of tracks is ``benchmarks/bench_association.py`` (results/association.md); the
tracker time of peers on identical detections comes from ``frame_stride.json``.
Writes benchmarks/results/speed.json and speed.md.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.detect.onnx_model import OnnxDetector, parse_hw  # noqa: E402
from amot_cli.io.sources import open_video  # noqa: E402
from amot_cli.pipeline import TrackOptions, track_sequence  # noqa: E402
from amot_cli.synth.writer import write_sequences  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from amot_cli.tracking.tracker import STEPS  # noqa: E402
from benchmarks import common  # noqa: E402

NAME = "speed"
TARGETS = {False: 25.0, True: 15.0}   # FPS: int8 default model, 1280x720, without / with video
STAGES = ("decode", "preprocess", "network", "decode_heads", "association", "draw", "encode")


def make_video(data_dir: Path, frames: int) -> Path:
    """The 1280x720 ``uav`` test video (written once per frame count)."""
    root = data_dir / f"speed-{frames}"
    written = sorted(root.glob("*.mp4"))
    if not written:
        written = [w.video for w in write_sequences(root, 1, frames, 4000, "uav", video=True,
                                                    overwrite=True) if w.video]
    return written[0]


def measure(model: Path, input_hw: tuple[int, int], video: Path, save_video: bool, repeats: int,
            threads: int | None) -> dict[str, Any]:
    """Median FPS and stage ms over ``repeats`` runs of one configuration."""
    detector = OnnxDetector(model, threads=threads, input_hw=input_hw)
    src = open_video(video)
    detector.detect(next(src.frames(max_frames=1))[1])   # session warm-up
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            res = track_sequence(src, detector, TrackerConfig.preset("amot"), Path(tmp),
                                 TrackOptions(save_video=save_video)).to_dict()
            runs.append(res)
    med = statistics.median
    return {"model": model.name, "source": detector.meta.source, "input_hw": list(input_hw),
            "save_video": save_video, "frames": runs[0]["frames"], "repeats": repeats,
            "fps_end_to_end": round(med(r["fps_end_to_end"] for r in runs), 2),
            "fps_all_runs": [r["fps_end_to_end"] for r in runs],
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
    lines += [f"Video: `{payload['video']}` (1280x720, {payload['rows'][0]['frames']} frames, synthetic "
              f"`uav`); tracker `preset(\"amot\")`; median of {payload['rows'][0]['repeats']} runs; "
              f"onnxruntime threads {payload['threads'] or 'default'}, BLAS threads "
              f"{payload['machine']['blas_threads_env']['OPENBLAS_NUM_THREADS'] or 'default'}.", ""]
    headers = ["model", "input", "video out", "FPS", *STAGES, *[f"assoc:{s}" for s in STEPS]]
    body = []
    for r in payload["rows"]:
        body.append([r["model"], "x".join(map(str, r["input_hw"])), "yes" if r["save_video"] else "no",
                     f"{r['fps_end_to_end']:.1f}", *[f"{r['stage_ms'][s]:.1f}" if s in r["stage_ms"] else "–"
                                                     for s in STAGES],
                     *[f"{r['association_ms'][s]:.2f}" for s in STEPS]])
    lines += ["### End-to-end FPS and mean ms per frame per stage", "", common.markdown_table(headers, body), ""]
    lines += ["### Targets (int8 default model, default input, 1280x720)", ""]
    tgt = []
    for r in payload["rows"]:
        if "int8" in r["model"] and r["input_hw"] == payload["default_hw"]:
            goal = TARGETS[r["save_video"]]
            tgt.append([f"{'with' if r['save_video'] else 'without'} video output", f"≥ {goal:.0f}",
                        f"{r['fps_end_to_end']:.1f}", "met" if r["fps_end_to_end"] >= goal else "NOT met"])
    lines += [common.markdown_table(["case", "target FPS", "measured", ""], tgt) if tgt else "(no int8 run)", ""]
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
    ap.add_argument("--sizes", nargs="+", default=["384x672", "608x1088"], help="input H x W")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--no-video-runs", action="store_true", help="skip the runs with video output")
    ap.add_argument("--data-dir", default=str(common.DEFAULT_DATA_DIR))
    ap.add_argument("--out", default=str(common.RESULTS_DIR))
    common.add_blas_arg(ap)
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    video = make_video(Path(args.data_dir), args.frames)
    sizes = [parse_hw(s) for s in args.sizes]
    rows = []
    for model in map(Path, args.models):
        for hw in sizes:
            for save in (False,) if args.no_video_runs else (False, True):
                r = measure(model, hw, video, save, args.repeats, args.threads)
                print(f"  {model.name} {hw[0]}x{hw[1]} video={save}: {r['fps_end_to_end']} FPS", file=sys.stderr)
                rows.append(r)
    det = OnnxDetector(Path(args.models[-1]))
    payload = {"benchmark": NAME, "command": common.command_line(), "machine": common.machine_info(),
               "model": common.model_info(det), "video": str(video), "threads": args.threads,
               "default_hw": list(det.meta.input_hw), "results_dir": str(args.out), "rows": rows}
    common.write_results(args.out, NAME, payload, render(payload))


if __name__ == "__main__":
    main()
