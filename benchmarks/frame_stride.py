"""Robustness to large displacements: HOTA, IDF1 and AssA against the frame stride (1..6) for AMOT,
our baseline and peer trackers, all on the SAME detections and embeddings.

    python benchmarks/frame_stride.py [--model M] [--frames 80] [--strides 1 2 3 4 5 6]
        [--peers-python /tmp/peers-venv/bin/python | --no-peers]

One detector pass per frame: AMOT (``preset("amot")``) and the baseline
(``preset("baseline")``) at every stride track in lockstep; the same pass writes the
detections to ``.npz`` (``peers_export.NpzSink``); then ``peers_run.py`` runs ByteTrack,
OC-SORT and BoT-SORT (ours embeddings) in the peers venv, and their MOT files are evaluated
here with the same code. Stride s feeds frames 1, 1+s, ... and is evaluated on the gt of
those frames only. The paper's figure is for cars: the ``car`` rows are reported too.
Writes benchmarks/results/frame_stride.json and frame_stride.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli.io.mot_text import read_mot  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from benchmarks import common  # noqa: E402
from benchmarks.common import COMBINED, TrackerSpec  # noqa: E402
from benchmarks.peers_export import NpzSink  # noqa: E402

NAME = "frame_stride"
OURS = {"amot": ("AMOT", "amot"), "baseline": ("baseline", "baseline")}
PEERS = {"bytetrack": "ByteTrack (roboflow trackers)", "ocsort": "OC-SORT (roboflow trackers)",
         "botsort": "BoT-SORT (boxmot, our embeddings)"}
PEERS_DIR = common.DEFAULT_DATA_DIR / "peers"
DEFAULT_PEERS_PYTHON = os.environ.get("AMOT_PEERS_PYTHON", "/tmp/peers-venv/bin/python")


def spec_name(key: str, stride: int) -> str:
    return key if stride == 1 else f"{key}_s{stride}"


def specs(args: argparse.Namespace) -> list[TrackerSpec]:
    return [TrackerSpec(spec_name(k, s), TrackerConfig.preset(preset), s, f"{label} stride {s}")
            for k, (label, preset) in OURS.items() for s in args.strides]


def extra_sinks(args: argparse.Namespace) -> list[NpzSink]:
    return [] if args.no_peers else [NpzSink(Path(args.peers_dir) / "npz")]


def run_peers(args: argparse.Namespace, seqs: list[common.BenchSeq]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run peers_run.py in the peers venv; evaluate its files. Returns (results, peers_run.json)."""
    py = Path(args.peers_python)
    if not py.is_file():
        print(f"peers: {py} not found; skipped (see benchmarks/README.md)", file=sys.stderr)
        return {}, {"skipped": f"{py} not found"}
    out_dir = Path(args.peers_dir) / "results"
    cmd = [str(py), str(Path(__file__).with_name("peers_run.py")), "--npz-dir", str(Path(args.peers_dir) / "npz"),
           "--out-dir", str(out_dir), "--strides", *map(str, args.strides)]
    print("  " + " ".join(cmd), file=sys.stderr)
    subprocess.run(cmd, check=True, stdout=sys.stderr)
    info = json.loads((out_dir / "peers_run.json").read_text())
    results: dict[str, Any] = {}
    for peer, label in PEERS.items():
        for s in args.strides:
            t = info["timing"].get(peer, {}).get(str(s))
            if t is None:
                continue
            tables = {q.name: read_mot(out_dir / peer / f"s{s}" / f"{q.name}.txt") for q in seqs}
            ms = t["ms_per_frame"]
            results[spec_name(peer, s)] = {
                "name": spec_name(peer, s), "label": f"{label} stride {s}", "stride": s,
                "params": info["params"].get(peer), "frames_fed": t["frames"],
                "metrics": common.evaluate_tables_by_split(seqs, tables, s),
                "tracker_ms_per_frame": ms, "tracker_fps": round(1000 / ms, 1) if ms > 0 else None}
    return results, info


def cell(result: dict[str, Any] | None, row: str, metric: str, group: str = "combined") -> str:
    """One metric of a split's group (``combined``, or the only split run) of a result."""
    if result is None:
        return "–"
    value = metric_value(result, row, metric, group)
    return "–" if value is None else common.fmt_cell(value, metric)


def metric_value(result: dict[str, Any], row: str, metric: str, group: str = "combined") -> float | None:
    groups = result["metrics"]
    g = groups.get(group) or (next(iter(groups.values())) if group == "combined" else None)
    return None if g is None else g.get(row, {}).get(metric)


def stride_table(strides: list[int], row: str, keys: list[str], metrics: tuple[str, ...] = ("IDF1", "AssA"),
                 group: str = "combined") -> Any:
    """A renderer: one line per tracker, ``metrics`` per stride (one split's group, or
    combined), then AMOT's margin over the best peer at each cell (percentage points)."""
    def render(results: dict[str, Any]) -> str:
        headers = ["tracker", *[f"s{s} {k}" for s in strides for k in metrics]]
        body = []
        for key in keys:
            if spec_name(key, strides[0]) not in results:
                continue
            label = results[spec_name(key, strides[0])]["label"].rsplit(" stride", 1)[0]
            cells = [cell(results.get(spec_name(key, s)), row, m, group) for s in strides for m in metrics]
            body.append([label, *cells])
        margins = []
        for s in strides:
            for m in metrics:
                ours = results.get(spec_name("amot", s))
                peers = [metric_value(results[spec_name(k, s)], row, m, group) for k in PEERS
                         if spec_name(k, s) in results]
                peers = [v for v in peers if v is not None]
                mine = None if ours is None else metric_value(ours, row, m, group)
                margins.append("–" if mine is None or not peers else f"{100 * (mine - max(peers)):+.1f}")
        if any(v != "–" for v in margins):
            body.append(["AMOT − best peer", *margins])
        what = "all classes" if row == COMBINED else f"class `{row}`"
        where = "COMBINED" if group == "combined" else f"split `{group}`"
        note = " (the paper's figure)" if row != COMBINED else ""
        return "\n".join([f"### {' / '.join(metrics)} against frame stride — {what}, {where}{note}", "",
                          common.markdown_table(headers, body), ""])
    return render


def speed_table(strides: list[int], keys: list[str]) -> Any:
    def render(results: dict[str, Any]) -> str:
        body = [[results[spec_name(k, 1)]["label"].rsplit(" stride", 1)[0],
                 f"{results[spec_name(k, 1)]['tracker_ms_per_frame']:.2f}"]
                for k in keys if spec_name(k, 1) in results]
        return "\n".join(["### Tracker update time on the same detections (stride 1)", "",
                          common.markdown_table(["tracker", "ms/frame (all classes)"], body), ""])
    return render


def finish(args: argparse.Namespace, seqs: list[common.BenchSeq], runs: dict[str, common.TrackerRun],
           det: common.DetectorStats, detector: common.OnnxDetector) -> dict[str, Any]:
    peer_results, info = ({}, {"skipped": "--no-peers"}) if args.no_peers else run_peers(args, seqs)
    keys = [*OURS, *PEERS]
    notes = ["Same detections and embeddings for every tracker; peers run per class (one instance "
             "per class, fed that class only); parameters in the JSON (`params`).",
             f"Peer packages: {json.dumps(info.get('versions', info))}"]
    if info.get("errors"):
        notes.append(f"Peer failures: {json.dumps(info['errors'])}")
    tables = [stride_table(args.strides, COMBINED, keys, ("HOTA", "IDF1", "AssA"))]
    tables += [stride_table(args.strides, COMBINED, keys, ("HOTA", "IDF1"), split) for split in args.splits]
    tables.append(stride_table(args.strides, "car", keys))
    if 1 in args.strides:
        tables.append(speed_table(args.strides, keys))
    return common.finish_benchmark(NAME, "Frame stride: AMOT vs baseline vs peers", args, seqs, specs(args),
                                   runs, det, detector, tables, notes, extra={"peers_run": info},
                                   more_results=peer_results)


def add_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--strides", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--peers-python", default=DEFAULT_PEERS_PYTHON, help="python of the peers venv")
    ap.add_argument("--peers-dir", default=str(PEERS_DIR), help="npz + peer results folder")
    ap.add_argument("--no-peers", action="store_true", help="ours only")


def main(argv: list[str] | None = None) -> None:
    common.standalone_main(__doc__, specs, finish, argv, add_args=add_args, extra_sinks=extra_sinks)


if __name__ == "__main__":
    main()
