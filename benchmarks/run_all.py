"""Rerun every benchmark with ONE command and rebuild benchmarks/RESULTS.md.

    python benchmarks/run_all.py --quick     # 3 seqs x 40 frames per split, speed: 1 run, default size
    python benchmarks/run_all.py             # 10 seqs x 80 frames per split, speed: 3 runs, both sizes

One detector pass feeds every tracker of ablation.py, sweeps.py, frame_stride.py and
id_switches.py at once (identical configs share a tracker) and writes the peers' npz; then peers_run.py
runs in the peers venv, each benchmark writes its results/<name>.json|.md, speed.py runs,
and RESULTS.md is rebuilt from the tables. The hand-written discussion of RESULTS.md
(between ``<!-- discussion -->`` and ``<!-- /discussion -->``) is kept.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import ablation, common, frame_stride, id_switches, speed, sweeps  # noqa: E402

MODES = {  # accuracy: frames, seqs per split; speed: frames, repeats, sizes
    "quick": {"frames": 40, "num_seqs": 3, "speed": ["--frames", "30", "--repeats", "1", "--sizes", "default"]},
    "full": {"frames": 80, "num_seqs": 10, "speed": ["--frames", "60", "--repeats", "3"]},
}
BENCHES = (ablation, sweeps, frame_stride, id_switches)
OPEN, CLOSE = "<!-- discussion -->", "<!-- /discussion -->"


def rebuild_results_md(out: Path, mode: str, argv: list[str], timings: dict[str, float]) -> Path:
    """RESULTS.md = header + every results/*.md table + the kept discussion block: benchmarks/RESULTS.md
    for the default ``--out``, else ``OUT/RESULTS.md`` (never a file beside a folder the user named)."""
    path = common.REPO / "benchmarks" / "RESULTS.md" if out.resolve() == common.RESULTS_DIR.resolve() \
        else out / "RESULTS.md"
    old = path.read_text() if path.is_file() else ""
    discussion = old[old.index(OPEN):old.index(CLOSE) + len(CLOSE)] if OPEN in old and CLOSE in old else \
        f"{OPEN}\n## Discussion\n\n(to be written)\n{CLOSE}"
    mach = common.machine_info()
    cmd = "python benchmarks/run_all.py " + " ".join(argv)
    lines = ["# amot benchmark results", "",
             f"Generated {dt.datetime.now().isoformat(timespec='minutes')} by `{cmd.strip()}` ({mode} mode) "
             f"on {mach['nproc']} x {mach['cpu']}"
             f"{' while the model-training job was running (load ' + format(mach['loadavg_1_5_15'][0], '.1f') + ')' if mach['loaded_by_training_job'] else ''}.",
             "Per-benchmark commands, model and machine are in each section header and JSON file "
             "(`benchmarks/results/`). How to rerun: `benchmarks/README.md`.", "",
             "Runtime of this run: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items()) + ".",
             "", discussion, ""]
    for name in ("real_footage", "appearance_real", "reid", "ablation", "sweeps", "frame_stride", "id_switches", "speed",
                 "association"):
        md = out / f"{name}.md"
        if md.is_file():
            lines += [md.read_text().rstrip(), ""]
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common.add_common_args(ap)
    frame_stride.add_args(ap)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fp32-model", default=None, help="fp32 model for speed.py (default: bundled)")
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    mode = "quick" if args.quick else "full"
    given = {a.split("=")[0] for a in argv}
    if "--frames" not in given:
        args.frames = MODES[mode]["frames"]
    if "--num-seqs" not in given:
        args.num_seqs = MODES[mode]["num_seqs"]
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    seqs = common.load_splits(args)
    timings["data"] = time.perf_counter() - t0
    detector = common.make_detector(args)
    specs = [s for b in BENCHES for s in b.specs(args)]
    unique = list({s.name: s for s in specs}.values())
    print(f"lockstep pass: {len(seqs)} sequences, {len(unique)} tracker rows", file=sys.stderr)
    t0 = time.perf_counter()
    runs, det = common.run_lockstep(seqs, detector, unique,
                                    [*frame_stride.extra_sinks(args), *id_switches.extra_sinks(args)])
    timings["lockstep pass"] = time.perf_counter() - t0
    for bench in BENCHES:
        t0 = time.perf_counter()
        bench.finish(args, seqs, runs, det, detector)
        timings[bench.NAME] = time.perf_counter() - t0
    if not args.skip_speed:
        t0 = time.perf_counter()
        models = [args.fp32_model or str(Path(args.model).with_name(common.FP32_MODEL)), args.model]
        speed.main(["--models", *models, "--threads", str(args.threads), "--data-dir", args.data_dir,
                    "--blas-threads", str(args.blas_threads),
                    "--out", args.out, *MODES[mode]["speed"]])
        timings["speed"] = time.perf_counter() - t0
    elif speed.rerender(args.out):
        print("speed: kept the last speed.json, re-rendered speed.md with the new tracker times",
              file=sys.stderr)
    timings["total"] = sum(timings.values())
    Path(args.out, "run_all.json").write_text(json.dumps(
        {"mode": mode, "argv": argv, "timings_s": {k: round(v, 1) for k, v in timings.items()},
         "machine": common.machine_info()}, indent=1) + "\n")
    print(f"wrote {rebuild_results_md(Path(args.out), mode, argv, timings)}; "
          + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()), file=sys.stderr)


if __name__ == "__main__":
    main()
