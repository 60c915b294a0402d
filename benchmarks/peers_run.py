"""Run peer trackers on OUR exported detections + embeddings; run inside the peers venv.

    /tmp/peers-venv/bin/python benchmarks/peers_run.py --npz-dir data/benchmarks/peers/npz \\
        --out-dir data/benchmarks/peers/results [--strides 1 2 3 4 5 6] [--trackers bytetrack ocsort botsort]

Imports only NumPy and the peer packages (no ``amot_cli``: the peers venv need not have it).
Peers (``benchmarks/requirements-peers.txt``):

* ``bytetrack``: roboflow ``trackers.ByteTrackTracker``  (boxes + scores)
* ``ocsort``:    roboflow ``trackers.OCSORTTracker``     (boxes + scores)
* ``botsort``:   ``boxmot`` ``BotSort`` with ``use_embeddings=True`` and our embeddings passed in
  ``Detections.embeddings`` (so no ReID model is built or downloaded); CMC off (our tracker
  has none either, and the npz holds no pixels).

Per class: one tracker instance per VisDrone class present in a sequence, fed only that
class's detections every fed frame (our tracker is per class too); output IDs are made
unique across classes (``class * 1_000_000 + peer id + 1``). Thresholds are set to ours where
the peer has the knob (high / new-track 0.4, low 0.2 for BoT-SORT, 30-frame buffer scaled
by the stride: ``frame_rate = fps / stride``); every other parameter is the package default.
Stride s feeds frames 1, 1+s, ... (original numbers kept in the output).

Writes ``<out>/<tracker>/s<stride>/<seq>.txt`` (MOTChallenge) and ``<out>/peers_run.json``
(versions, parameters, update time per frame).
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any, Callable

import numpy as np

HIGH, LOW, BUFFER = 0.4, 0.2, 30


class Peer:
    """Per-class wrapper: ``update(boxes, scores, embs) -> (ids, boxes_xyxy, scores)``."""

    def __init__(self, make: Callable[[], Any], kind: str) -> None:
        self.tracker, self.kind = make(), kind

    def update(self, boxes: np.ndarray, scores: np.ndarray, embs: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.kind == "roboflow":
            import supervision as sv

            det = sv.Detections(xyxy=boxes.astype(np.float32), confidence=scores.astype(np.float32),
                                class_id=np.zeros(len(scores), int))
            out = self.tracker.update(det)
            keep = np.asarray(out.tracker_id) >= 0
            conf = out.confidence if out.confidence is not None else np.ones(len(out))
            return np.asarray(out.tracker_id)[keep], out.xyxy[keep], np.asarray(conf)[keep]
        import torch
        from boxmot.structures import Boxes, Detections

        self._n = getattr(self, "_n", 0) + 1
        det = Detections(geometry=Boxes(torch.from_numpy(boxes.astype(np.float32))),
                         scores=torch.from_numpy(scores.astype(np.float32)),
                         class_ids=torch.zeros(len(scores), dtype=torch.int64), sample_id=f"f{self._n}",
                         embeddings=torch.from_numpy(embs.astype(np.float32)))
        out = self.tracker.update(det, None)
        return (out.track_ids.numpy(), out.geometry.values.numpy(), out.scores.numpy())


def factory(name: str, frame_rate: float) -> Callable[[], Peer]:
    """A constructor of one per-class peer tracker at ``frame_rate`` (fps / stride)."""
    if name == "bytetrack":
        import trackers

        return lambda: Peer(lambda: trackers.ByteTrackTracker(
            lost_track_buffer=BUFFER, frame_rate=frame_rate, track_activation_threshold=HIGH,
            high_conf_det_threshold=HIGH), "roboflow")
    if name == "ocsort":
        import trackers

        return lambda: Peer(lambda: trackers.OCSORTTracker(
            lost_track_buffer=BUFFER, frame_rate=frame_rate, high_conf_det_threshold=HIGH), "roboflow")
    if name == "botsort":
        from boxmot.trackers.box.botsort.tracker import BotSort

        logging.getLogger("boxmot").setLevel(logging.WARNING)
        return lambda: Peer(lambda: BotSort(
            track_high_thresh=HIGH, track_low_thresh=LOW, new_track_thresh=HIGH, track_buffer=BUFFER,
            frame_rate=max(1, int(round(frame_rate))), use_cmc=False, use_embeddings=True), "boxmot")
    raise SystemExit(f"unknown peer {name!r}")


PARAMS = {
    "bytetrack": f"trackers.ByteTrackTracker(lost_track_buffer={BUFFER}, frame_rate=fps/stride, "
                 f"track_activation_threshold={HIGH}, high_conf_det_threshold={HIGH})",
    "ocsort": f"trackers.OCSORTTracker(lost_track_buffer={BUFFER}, frame_rate=fps/stride, "
              f"high_conf_det_threshold={HIGH})",
    "botsort": f"boxmot BotSort(track_high_thresh={HIGH}, track_low_thresh={LOW}, new_track_thresh={HIGH}, "
               f"track_buffer={BUFFER}, frame_rate=round(fps/stride), use_cmc=False, use_embeddings=True)",
}


def track_file(npz: Path, name: str, stride: int, out_txt: Path) -> tuple[int, float]:
    """Track one sequence; returns (frames fed, seconds in the peer's update calls)."""
    d = np.load(npz)
    frames, boxes, scores, classes, embs = (d[k] for k in ("frames", "boxes_xyxy", "scores", "classes",
                                                           "embeddings"))
    make = factory(name, float(d["fps"]) / stride)
    peers = {int(c): make() for c in np.unique(classes)}
    lines: list[str] = []
    fed, spent = 0, 0.0
    order = np.argsort(frames, kind="stable")
    frames, boxes, scores, classes, embs = frames[order], boxes[order], scores[order], classes[order], embs[order]
    starts = np.searchsorted(frames, np.arange(1, int(d["num_frames"]) + 2))
    for f in range(1, int(d["num_frames"]) + 1, stride):
        sl = slice(starts[f - 1], starts[f])
        fed += 1
        for c, peer in peers.items():
            m = classes[sl] == c
            t0 = time.perf_counter()
            ids, out_boxes, out_scores = peer.update(boxes[sl][m], scores[sl][m], embs[sl][m])
            spent += time.perf_counter() - t0
            for tid, b, s in zip(ids.tolist(), out_boxes.tolist(), np.asarray(out_scores).tolist()):
                gid = c * 1_000_000 + int(tid) + 1
                lines.append(f"{f},{gid},{b[0]:.2f},{b[1]:.2f},{b[2] - b[0]:.2f},{b[3] - b[1]:.2f},"
                             f"{float(s):.4f},{c},-1,-1")
    out_txt.parent.mkdir(parents=True, exist_ok=True)
    out_txt.write_text("\n".join(lines) + ("\n" if lines else ""))
    return fed, spent


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("numpy", "scipy", "trackers", "supervision", "boxmot", "torch", "lapx", "filterpy",
                "opencv-python"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # noqa: BLE001 - not installed
            out[pkg] = "not installed"
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--npz-dir", required=True)
    ap.add_argument("--out-dir", required=True)
    ap.add_argument("--strides", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--trackers", nargs="+", default=["bytetrack", "ocsort", "botsort"])
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    files = sorted(Path(args.npz_dir).glob("*.npz"))
    report: dict[str, Any] = {"versions": versions(), "params": {}, "timing": {}, "errors": {}}
    for name in args.trackers:
        report["params"][name] = PARAMS.get(name)
        for stride in args.strides:
            fed, spent = 0, 0.0
            try:
                for npz in files:
                    n, s = track_file(npz, name, stride, Path(args.out_dir) / name / f"s{stride}" /
                                      f"{npz.stem}.txt")
                    fed, spent = fed + n, spent + s
            except Exception as exc:  # noqa: BLE001 - reported, the other peers still run
                report["errors"][name] = f"{type(exc).__name__}: {exc}"
                print(f"{name}: FAILED: {report['errors'][name]}")
                break
            report["timing"].setdefault(name, {})[str(stride)] = {
                "frames": fed, "update_s": round(spent, 4),
                "ms_per_frame": round(1000 * spent / max(fed, 1), 3)}
            print(f"{name} stride {stride}: {fed} frames, {1000 * spent / max(fed, 1):.2f} ms/frame")
    out = Path(args.out_dir) / "peers_run.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
