"""A/B speed of two source trees of amot on one video, in the same run: per stage, end to end,
network alone, and whether the result files are byte-identical.

    python benchmarks/ab_speed.py --tree before=/path/to/old/checkout --tree after=. \\
        [--video V.mp4] [--frames 120] [--repeats 5] [--threads 2] [--save-video]

Each repeat runs every tree once, in turn (A B A B ...), each in a fresh process with that
tree first on ``sys.path`` (so each uses its own ``amot_cli``), on the same video (default:
the 1280x720 synthetic ``uav`` clip of ``speed.py``), with ``preset("amot")``, the bundled
int8 model and ``--threads`` onnxruntime threads. A run first profiles each stage's CPU time serially
(decode, pre-process, network -- process CPU, onnxruntime's pool included --, head decoding,
association, one frame at a time), then times the network alone (one ``session.run`` after
the other on the video's input tensors, median ms) and ``track_sequence`` end to end (the
``amot track`` code). Reported: medians over repeats, and
the ratio of end-to-end FPS to network-alone FPS. The machine may be shared: compare ratios
and same-run numbers; the load average is recorded. Writes results/ab_speed.json and .md.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

CHILD = r"""
import json, statistics, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.io.sources import open_video
from amot_cli.pipeline import TrackOptions, track_sequence
from amot_cli.tracking.config import TrackerConfig
video, model, threads, save, out = sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5] == "1", sys.argv[6]
det = OnnxDetector(model, threads=threads)
src = open_video(Path(video))
# serial per-stage CPU profile, one stage at a time per frame (thread CPU; the network's
# process CPU includes onnxruntime's pool): comparable across trees whatever the load
from amot_cli.tracking.tracker import Tracker
cpu = dict.fromkeys(("decode", "preprocess", "network", "decode_heads", "association"), 0.0)
tracker, tensors, frames = Tracker(TrackerConfig.preset("amot"), frame_rate=src.fps), [], iter(src.frames())
while True:
    c = time.thread_time()
    try:
        _, img = next(frames)
    except StopIteration:
        break
    cpu["decode"] += time.thread_time() - c
    c = time.thread_time(); tensor, lb = det.preprocess(img); cpu["preprocess"] += time.thread_time() - c
    tensors.append(tensor)
    c = time.process_time(); heads = det.run(tensor); cpu["network"] += time.process_time() - c
    c = time.thread_time(); dets, reid = det.decode(heads, lb, img.shape[:2]); cpu["decode_heads"] += time.thread_time() - c
    c = time.thread_time(); tracker.update(dets, reid, img.shape[:2]); cpu["association"] += time.thread_time() - c
stage_cpu = {k: 1000 * v / len(tensors) for k, v in cpu.items()}
det.run(tensors[0])
times = []
c0 = time.process_time()
for t in tensors:
    t0 = time.perf_counter(); det.run(t); times.append(time.perf_counter() - t0)
net_cpu = 1000 * (time.process_time() - c0) / len(tensors)
c0 = time.process_time()
res = track_sequence(src, det, TrackerConfig.preset("amot"), Path(out), TrackOptions(save_video=save))
cpu_frame = 1000 * (time.process_time() - c0) / res.frames
d = res.to_dict()
print(json.dumps({"network_alone_ms": 1000 * statistics.median(times), "fps": d["fps_end_to_end"],
                  "network_alone_cpu_ms": net_cpu, "cpu_ms_per_frame": cpu_frame,
                  "stage_cpu_ms": stage_cpu,
                  "stage_ms": d["stage_ms"], "association_ms": d["association_ms"],
                  "frames": d["frames"], "result": res.outputs[0]}))
"""


def run_tree(tree: Path, video: Path, model: Path, threads: int, save: bool, out: Path) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(tree), str(video), str(model),
                           str(threads), "1" if save else "0", str(out)],
                          capture_output=True, text=True, env=env)
    if proc.returncode:
        raise SystemExit(f"{tree}: the timing run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    from benchmarks import common, speed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", required=True, help="NAME=PATH, two or more")
    ap.add_argument("--video", default=None)
    ap.add_argument("--model", default=str(REPO / "models" / common.INT8_MODEL))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--save-video", action="store_true")
    ap.add_argument("--data-dir", default=str(common.DEFAULT_DATA_DIR))
    ap.add_argument("--out", default=str(common.RESULTS_DIR))
    args = ap.parse_args(argv)
    trees = dict(t.split("=", 1) for t in args.tree)
    video = Path(args.video) if args.video else speed.make_video(Path(args.data_dir), args.frames)
    load_start = os.getloadavg()
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    identical = True
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            texts = {}
            for name, path in trees.items():
                out = Path(tmp) / f"{name}-{k}"
                out.mkdir()
                r = run_tree(Path(path).resolve(), video, Path(args.model), args.threads,
                             args.save_video, out)
                texts[name] = Path(r["result"]).read_bytes()
                runs[name].append(r)
                print(f"repeat {k} {name}: {r['fps']} FPS, network alone {r['network_alone_ms']:.2f} ms, "
                      f"stages {r['stage_ms']}", flush=True)
            identical &= len(set(texts.values())) == 1
    med = statistics.median
    summary = {}
    for name, rs in runs.items():
        fps, net = med(r["fps"] for r in rs), med(r["network_alone_ms"] for r in rs)
        summary[name] = {"fps_end_to_end": round(fps, 2), "network_alone_ms": round(net, 2),
                         "fps_network_alone": round(1000 / net, 2), "ratio": round(fps * net / 1000, 3),
                         "ratio_in_run": round(med(r["fps"] * r["stage_ms"]["network"] / 1000 for r in rs), 3),
                         "cpu_ms_per_frame": round(med(r["cpu_ms_per_frame"] for r in rs), 2),
                         "network_alone_cpu_ms": round(med(r["network_alone_cpu_ms"] for r in rs), 2),
                         "stage_ms": {s: round(med(r["stage_ms"][s] for r in rs), 2) for s in rs[0]["stage_ms"]},
                         "association_ms": {s: round(med(r["association_ms"][s] for r in rs), 3)
                                            for s in rs[0]["association_ms"]},
                         "stage_cpu_ms": {s: round(med(r["stage_cpu_ms"][s] for r in rs), 2)
                                          for s in rs[0]["stage_cpu_ms"]},
                         "fps_all_runs": [r["fps"] for r in rs]}
    payload = {"benchmark": "ab_speed", "command": common.command_line(), "video": str(video),
               "trees": trees, "threads": args.threads, "save_video": args.save_video,
               "repeats": args.repeats, "frames": runs[next(iter(runs))][0]["frames"],
               "load_avg_start": load_start, "load_avg_end": os.getloadavg(),
               "identical_outputs": identical, "results": summary}
    lines = [f"## A/B speed: {', '.join(trees)}", "",
             f"Command: `{payload['command']}`  ", f"Video `{video}`, {payload['frames']} frames, "
             f"threads {args.threads}, video output {'on' if args.save_video else 'off'}, medians of "
             f"{args.repeats} interleaved repeats; load average {tuple(round(x, 2) for x in load_start)} "
             f"at start, {tuple(round(x, 2) for x in payload['load_avg_end'])} at end. Result files "
             f"identical across trees and repeats: {'yes' if identical else 'NO'}.", ""]
    stages = list(next(iter(summary.values()))["stage_ms"])
    headers = ["tree", "FPS", "network alone FPS", "ratio", "ratio in run", "CPU ms/frame",
               "network alone CPU ms", *stages]
    body = [[n, r["fps_end_to_end"], r["fps_network_alone"], r["ratio"], r["ratio_in_run"],
             r["cpu_ms_per_frame"], r["network_alone_cpu_ms"],
             *[r["stage_ms"].get(s, "–") for s in stages]] for n, r in summary.items()]
    lines += [common.markdown_table(headers, body), ""]
    cpu_stages = list(next(iter(summary.values()))["stage_cpu_ms"])
    lines += ["Serial CPU ms per frame and stage (each stage alone, one frame at a time):", "",
              common.markdown_table(["tree", *cpu_stages, "sum"],
                                    [[n, *[r["stage_cpu_ms"][s] for s in cpu_stages],
                                      round(sum(r["stage_cpu_ms"].values()), 2)]
                                     for n, r in summary.items()]), ""]
    steps = list(next(iter(summary.values()))["association_ms"])
    lines += [common.markdown_table(["tree", *[f"assoc:{s}" for s in steps]],
                                    [[n, *[r["association_ms"][s] for s in steps]] for n, r in summary.items()]), ""]
    common.write_results(args.out, "ab_speed_video" if args.save_video else "ab_speed", payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
