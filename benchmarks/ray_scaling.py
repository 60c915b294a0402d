"""Batch throughput of ``amot track --ray`` with 1 and 2 Ray workers, against local runs, and the
numbers behind a scaling model for N nodes.

Runs on this machine only, inside a private network + PID namespace (Ray binds to the
machine's network interface even when told 127.0.0.1; in the namespace the only interface
is loopback, and leaving it ends every Ray process), so it needs root for ``unshare``::

    nice -n 10 python benchmarks/ray_scaling.py            # 4 sequences x 60 frames, 2 rounds
    python benchmarks/ray_scaling.py --num-seqs 2 --frames 20 --rounds 1   # smoke

What runs, all as ``amot track <4 videos> --threads 1 --quiet`` subprocesses timed from the
outside (process start, model load and ``ray.init`` included), in rounds so that the noisy
shared machine hits every configuration alike:

* phase 1, a Ray cluster of one node with 1 CPU: ``local`` (1 process) and ``ray x1``;
* phase 2, a second 1-CPU node joined: ``local`` again, ``local --workers 2`` and ``ray x2``,
  and ``ray x2 shipped`` on a copy of the videos that the nodes cannot see (a tmpfs is
  mounted over it in the nodes' mount namespace), so the driver ships them.

The data are synthetic (``amot synth``, preset uav, 640x360, 30 fps) in ``data/benchmarks/``.
Writes ``benchmarks/results/ray_scaling.json`` and ``.md`` (tables + the scaling model with
the measured numbers filled in).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from common import DEFAULT_DATA_DIR, RESULTS_DIR, command_line, machine_info, write_results  # noqa: E402

PORT = 6393
ADDRESS = f"127.0.0.1:{PORT}"


def amot(*args: object) -> list[str]:
    return [sys.executable, "-c", "from amot_cli.cli import main; main()", *map(str, args)]


def make_data(root: Path, num_seqs: int, frames: int) -> list[Path]:
    """``num_seqs`` synthetic mp4 clips (same arguments give identical files)."""
    from amot_cli.synth.writer import write_sequences

    folder = root / f"ray-n{num_seqs}-f{frames}"
    if not (folder / "done").is_file():
        shutil.rmtree(folder, ignore_errors=True)
        write_sequences(folder, num_seqs, frames, seed=4000, preset="uav", size=(640, 360), video=True)
        (folder / "done").write_text("ok\n")
    return sorted(folder.glob("*.mp4"))


def ray_start(work: Path, extra: list[str], hidden: Path) -> None:
    ray = [sys.executable, "-m", "ray.scripts.scripts", "start", "--node-ip-address", "127.0.0.1",
           "--num-cpus", "1", "--disable-usage-stats", "--temp-dir", str(work / "ray"),
           "--object-store-memory", str(200 * 1024 * 1024)] + extra
    script = f"mount -t tmpfs tmpfs {hidden} && exec {' '.join(ray)}"  # the nodes cannot see `hidden`
    p = subprocess.run(["unshare", "-m", "bash", "-c", script], capture_output=True, text=True, timeout=300)
    if p.returncode != 0:
        raise SystemExit(f"ray start failed: {p.stderr[-2000:]}")


def timed_run(label: str, sources: list[Path], out: Path, extra: list[str]) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    p = subprocess.run(amot("track", *sources, "-o", out, "--threads", "1", "--quiet", *extra),
                       capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{label}: amot failed ({p.returncode}): {p.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    seqs = summary["sequences"]
    frames = sum(s["frames"] for s in seqs)
    result_bytes = sum((out / f"{s['name']}.{ext}").stat().st_size for s in seqs for ext in ("txt", "mp4"))
    return {"label": label, "wall_s": wall, "frames": frames, "fps": frames / wall,
            "seq_wall_s": [s["wall_s"] for s in seqs], "seq_fps": [s["frames"] / s["wall_s"] for s in seqs],
            "result_bytes": result_bytes, "ray": [s.get("ray") for s in seqs],
            "loadavg_1": os.getloadavg()[0]}


def inside(args: argparse.Namespace) -> None:
    work = Path(args.work)
    videos = make_data(Path(args.data_dir), args.num_seqs, args.frames)
    hidden = work / "hidden"
    hidden.mkdir(parents=True, exist_ok=True)
    shipped = [Path(shutil.copy(v, hidden / v.name)) for v in videos]
    env_ray = ["--ray", ADDRESS]
    runs: list[dict] = []
    ray_start(work, ["--head", "--port", str(PORT), "--include-dashboard=false"], hidden)
    phase1 = [("local", videos, []), ("ray x1", videos, env_ray)]
    phase2 = [("local", videos, []), ("local --workers 2", videos, ["--workers", "2"]),
              ("ray x2", videos, env_ray), ("ray x2 shipped", shipped, env_ray)]
    for phase, plan in ((1, phase1), (2, phase2)):
        if phase == 2:
            ray_start(work, ["--address", ADDRESS], hidden)  # the second node joins
        for _ in range(args.rounds):
            for label, sources, extra in plan:
                runs.append({**timed_run(label, sources, work / "o", extra), "phase": phase})
                print(f"phase {phase} {label}: {runs[-1]['fps']:.2f} frames/s", flush=True)
    model = REPO / "models" / "amot-synth-s-int8.onnx"
    payload = {"machine": machine_info(), "command": args.command, "num_seqs": args.num_seqs,
               "frames_per_seq": args.frames, "size": [640, 360], "model": model.name,
               "model_bytes": model.stat().st_size, "source_bytes": sum(v.stat().st_size for v in videos),
               "runs": runs}
    Path(args.report).write_text(json.dumps(payload, indent=1))


def median(runs: list[dict], label: str, key: str, phase: int | None = None) -> float:
    vals = [r[key] for r in runs if r["label"] == label and (phase is None or r["phase"] == phase)]
    return statistics.median(vals) if vals else float("nan")


def render(p: dict) -> str:
    runs = p["runs"]
    frames = runs[0]["frames"]
    rows = [("local (1 process)", "local", 1), ("ray x1 (1 node, 1 CPU)", "ray x1", 1),
            ("local (1 process)", "local", 2), ("local --workers 2", "local --workers 2", 2),
            ("ray x2 (2 nodes x 1 CPU)", "ray x2", 2), ("ray x2, sources shipped", "ray x2 shipped", 2)]
    base = {ph: median(runs, "local", "fps", ph) for ph in (1, 2)}
    lines = ["## Ray batch throughput on this 2-core machine", "",
             f"{p['num_seqs']} synthetic sequences x {p['frames_per_seq']} frames ({frames} frames, "
             f"{p['size'][0]}x{p['size'][1]}), model {p['model']}, `--threads 1`, annotated video on. "
             "Wall time of the whole `amot track` command (start-up included); median of the rounds; "
             "ratio = against the local 1-process run of the same phase.", "",
             "| phase | run | wall s | frames/s | ratio vs local | per-sequence tracking fps | load avg (1 min) |",
             "|---|---|---|---|---|---|---|"]
    for title, label, ph in rows:
        fps = median(runs, label, "fps", ph)
        seq_fps = [f for r in runs if r["label"] == label and r["phase"] == ph for f in r["seq_fps"]]
        lines.append(f"| {ph} | {title} | {median(runs, label, 'wall_s', ph):.1f} | {fps:.2f} | "
                     f"{fps / base[ph]:.2f} | {statistics.median(seq_fps):.2f} | "
                     f"{median(runs, label, 'loadavg_1', ph):.1f} |")
    m = model_numbers(p)
    rounds = len([r for r in runs if r["label"] == "ray x1"])
    lines += ["", f"{rounds} rounds; machine: {p['machine']['nproc']} cores ({p['machine']['cpu']}), shared with "
              "other users' jobs (the load average column: runnable tasks on the 2 cores). "
              f"Reading: one task tracks at {m['f1']:.1f} frames/s; two at once at {m['f1_x2']:.1f} each, "
              f"{2 * m['f1_x2']:.1f} together, so the second core added {100 * (2 * m['f1_x2'] / m['f1'] - 1):.0f} % "
              "of compute on this loaded machine, and the longer Ray start-up (below) takes that back on "
              "a 4-sequence batch. Two Ray workers on one shared 2-core box measure Ray's overhead, not "
              "its scaling; across nodes each worker has its own cores (the model below)."]
    lines += ["", "## The numbers that feed the scaling model", "",
              "| quantity | measured |", "|---|---|",
              f"| f1: frames/s of one 1-thread task (median over sequences, ray x1) | {m['f1']:.2f} |",
              f"| f1 with 2 tasks on the 2 cores (ray x2) | {m['f1_x2']:.2f} |",
              f"| start-up of a local run (wall - sum of sequence times, local) | {m['start_local']:.1f} s |",
              f"| start-up + dispatch of a Ray run (same, ray x1) | {m['start_ray']:.1f} s |",
              f"| model put once into the object store | {p['model_bytes'] / 1e6:.2f} MB |",
              f"| results back to the driver (txt + mp4) | {m['result_per_frame'] / 1e3:.1f} kB/frame |",
              f"| sources shipped (when not visible) | {m['source_per_frame'] / 1e3:.1f} kB/frame |",
              f"| extra wall time from shipping (ray x2 shipped - ray x2) | {m['ship_extra']:.1f} s |", ""]
    lines += scaling_model(p, m)
    return "\n".join(lines)


def model_numbers(p: dict) -> dict:
    runs = p["runs"]
    frames = runs[0]["frames"]
    r1 = [r for r in runs if r["label"] == "ray x1"]
    r2 = [r for r in runs if r["label"] == "ray x2"]
    loc = [r for r in runs if r["label"] == "local"]
    return {"f1": statistics.median(f for r in r1 for f in r["seq_fps"]),
            "f1_x2": statistics.median(f for r in r2 for f in r["seq_fps"]),
            "start_local": statistics.median(r["wall_s"] - sum(r["seq_wall_s"]) for r in loc),
            "start_ray": statistics.median(r["wall_s"] - sum(r["seq_wall_s"]) for r in r1),
            "result_per_frame": statistics.median(r["result_bytes"] for r in r1) / frames,
            "source_per_frame": p["source_bytes"] / frames,
            "ship_extra": median(runs, "ray x2 shipped", "wall_s") - median(runs, "ray x2", "wall_s")}


def scaling_model(p: dict, m: dict) -> list[str]:
    """The written model with the measured numbers in it."""
    link = 125e6  # a 1 Gbit/s driver link, bytes/s
    cap = link / m["result_per_frame"]
    cap_ship = link / (m["result_per_frame"] + m["source_per_frame"])
    return [
        "## Scaling model for N nodes", "",
        "One Ray task per sequence, each asking for `--threads` CPUs (here 1). With N nodes of c "
        "cores, S sequences of L frames, a task tracking at f1 frames/s, and start-up T0:", "",
        "    T(N) ~ T0 + ceil(S / (N*c)) * L / f1        throughput = S*L / T(N)", "",
        f"* **What each sequence costs**: L / f1 on one core (f1 = {m['f1']:.1f} frames/s here with the "
        f"bundled int8 model at 640x360 on a shared, loaded core; {m['f1_x2']:.1f} with both cores busy), "
        "plus one detector build per worker process (the model is cached per node by its SHA-256).",
        f"* **Start-up T0**: {m['start_ray']:.1f} s for a Ray run against {m['start_local']:.1f} s locally "
        "(driver start, model load for the summary, `ray.init`, putting the model once, scheduling). "
        "It is paid once per batch, so it matters only for batches of a few short clips.",
        f"* **What crosses the network**: the model once per node ({p['model_bytes'] / 1e6:.1f} MB), "
        f"the results back to the driver ({m['result_per_frame'] / 1e3:.1f} kB per frame: the H.264 video "
        "dominates; `--no-save-video` leaves only the text rows), and, only for sources the workers "
        f"cannot see at the same path, the source itself ({m['source_per_frame'] / 1e3:.1f} kB per frame "
        f"for these clips; shipping changed the wall time by {m['ship_extra']:+.1f} s here, on loopback).",
        "* **Where it stops scaling**:",
        "  1. *Granularity*: a sequence is never split, so speed-up <= min(N*c, S) and the batch "
        "ends with the longest sequence (L_max / f1); a batch of one long video does not scale.",
        f"  2. *The driver's link*: every frame's results go through the driver. At 1 Gbit/s that is "
        f"about {cap:,.0f} frames/s (results only) or {cap_ship:,.0f} frames/s with shipped sources, "
        f"i.e. ~{cap / m['f1']:,.0f} (or ~{cap_ship / m['f1']:,.0f}) busy cores before the link, not the "
        "cluster, is the limit; shared storage for sources removes the second term.",
        "  3. *Per-core speed*: f1 falls when the cores of a node share memory bandwidth and caches; "
        f"the x2 row (f1 {m['f1_x2']:.1f} vs {m['f1']:.1f}) is that effect on this machine, where other "
        "users' jobs also compete. Adding nodes does not pay it.",
        "  4. *Ray overheads* (task dispatch, object store, the progress actor) are milliseconds per "
        "sequence: negligible next to L / f1 for any real clip.",
        "", *prediction(m, cap)]


def prediction(m: dict, link_cap_fps: float, seqs: int = 64, frames: int = 900, cores: int = 2) -> list[str]:
    """The model evaluated for a batch of ``seqs`` clips of ``frames`` frames on N nodes of
    ``cores`` cores, with this machine's per-core speed when all its cores are busy."""
    f, t0 = m["f1_x2"], m["start_ray"]
    lines = [f"Predicted by the model for {seqs} clips of {frames} frames (30 s at 30 fps) on N nodes "
             f"like this one ({cores} cores, f1 = {f:.1f} frames/s with all cores busy, T0 = {t0:.1f} s):", "",
             "| N nodes | busy cores | batch time | frames/s | speed-up vs N=1 |", "|---|---|---|---|---|"]
    base = None
    for n in (1, 2, 4, 8, 16, 32, 64):
        t = t0 + -(-seqs // (n * cores)) * frames / f
        fps = min(seqs * frames / t, link_cap_fps)
        base = base or fps
        lines.append(f"| {n} | {min(n * cores, seqs)} | {t / 60:.1f} min | {fps:,.0f} | {fps / base:.1f} |")
    lines += ["", f"Past N = {seqs // cores} nodes the {seqs} sequences are all running at once and the batch "
              f"time is one clip's {frames / f / 60:.1f} min plus T0: more nodes add nothing (granularity)."]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-seqs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--data-dir", default=str(DEFAULT_DATA_DIR))
    ap.add_argument("--out-dir", default=str(RESULTS_DIR))
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite ray_scaling.md from the existing ray_scaling.json")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", help=argparse.SUPPRESS)
    ap.add_argument("--report", help=argparse.SUPPRESS)
    ap.add_argument("--command", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inside:
        inside(args)
        return
    if args.render_only:
        payload = json.loads((Path(args.out_dir) / "ray_scaling.json").read_text())
        write_results(args.out_dir, "ray_scaling", payload, render(payload))
        return
    import tempfile

    with tempfile.TemporaryDirectory(prefix="amot-ray-bench-") as tmp:
        report = Path(tmp) / "report.json"
        inner = [sys.executable, str(Path(__file__).resolve()), "--inside", "--work", tmp, "--report", str(report),
                 "--num-seqs", str(args.num_seqs), "--frames", str(args.frames), "--rounds", str(args.rounds),
                 "--data-dir", args.data_dir, "--command", command_line()]
        env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        script = "ip link set lo up && exec " + " ".join(f"'{a}'" for a in inner)
        p = subprocess.run(["unshare", "-n", "-p", "-f", "--mount-proc", "bash", "-c", script], env=env)
        if p.returncode != 0 or not report.is_file():
            raise SystemExit(f"benchmark failed ({p.returncode}); needs root for unshare and `pip install -e .[ray]`")
        payload = json.loads(report.read_text())
    write_results(args.out_dir, "ray_scaling", payload, render(payload))


if __name__ == "__main__":
    main()
