"""Where each tracker's false positives come from, with an embedding good by construction.

    python benchmarks/fp_sources.py [--frames 80] [--num-seqs 10] [--splits uav hard]

Data: the scenes of the fixed benchmark split (``amot synth`` presets ``uav`` seed 2000 and
``hard`` seed 3000, or those of ``--split-seeds``; the sequence seeds ``benchmarks/common.py``
writes), ground truth only
(no rendering, no network). An oracle detector (``tests/tracking_scenes.py``) makes each
frame's detections and stride-4 ReID map (synthetic, so the embedding is good by
construction):

* objects with visibility >= ``--map-vis`` are in the map: their identity vector (+ noise,
  ``--emb-noise``) at the centre cell with the true sub-cell offset, weaker copies around
  it; a tenth of the identities come in look-alike pairs (cosine 0.9);
* such an object is detected with probability (1 - ``--miss``) * clip((vis - map_vis) /
  0.35, 0, 1); box corners + N(0, 0.5 px + 4 % of w/h); score 0.2 + 0.75 * vis * U(0.7, 1)
  (so half-hidden objects fall into the low stage);
* ``--clutter`` false detections per frame (Poisson), random boxes and vectors, score
  U(0.15, 0.6).

Every tracker sees the same frames. Evaluation: ``amot_cli.metrics`` (VisDrone rules, as
the other benchmarks). Attribution: each output box is matched to the ground truth per
class and frame exactly as CLEAR does (Hungarian on 1000 * continues-previous-match + IoU,
IoU >= 0.5, after the VisDrone ignored-region and visibility-flag filtering; the FP totals
are checked against ``CLR_FP``), and every unmatched box (an FP) is put in one category by
how the tracker produced it (``CATEGORIES``).

Writes benchmarks/results/fp_sources.json and fp_sources.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from amot_cli.detections import Detections, ReidFrame
from amot_cli.io.mot_text import MotTable
from amot_cli.metrics.preprocess import VISDRONE_EVAL_IDS, VISDRONE_IGNORED, inside_ignored
from amot_cli.metrics.seqdata import EPS, box_iou
from amot_cli.synth.presets import get_preset
from amot_cli.synth.scene import SyntheticScene
from amot_cli.synth.writer import gt_rows, sequence_seed
from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.costs import iou_matrix
from amot_cli.tracking.track import STAGE_1, STAGE_2, STAGE_3, STAGE_UNCONFIRMED, TrackState

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import common  # noqa: E402
from benchmarks.common import BenchSeq, TrackerSink, TrackerSpec  # noqa: E402

sys.path.insert(0, str(common.REPO / "tests"))       # the oracle scene builder of the tests
from tracking_scenes import Gt, SceneOptions, iter_scene  # noqa: E402

NAME = "fp_sources"
P = TrackerConfig.preset
SIZE_WH = (1280, 720)

CATEGORIES = {
    "mtc": "MTC continuation (Kalman box, no detection)",
    "clutter": "track on a clutter detection",
    "unevaluated": "detection of an object not evaluated (visibility < 0.25)",
    "noisy_det": "detection box itself off its object (IoU < 0.5)",
    "second_track": "good box, but its object is matched to another track",
    "box_off": "output box off a good detection (a Kalman box: output_box kalman)",
}
STAGE_NAMES = {STAGE_1: "stage 1", STAGE_2: "stage 2", STAGE_3: "stage 3 (low)",
               STAGE_UNCONFIRMED: "unconfirmed", -1: "new (frame 1)"}


def specs() -> list[TrackerSpec]:
    return [
        TrackerSpec("baseline", P("baseline"), label="baseline"),
        TrackerSpec("baseline_kalman", P("baseline", output_box="kalman"),
                    label="baseline, Kalman output boxes"),
        TrackerSpec("amot", P("amot"), label="AMOT (paper defaults)"),
        TrackerSpec("amot_kalman", P("amot", output_box="kalman"), label="AMOT, Kalman output boxes"),
        TrackerSpec("amot_nomtc", P("amot", mtc=False), label="AMOT, MTC off"),
        TrackerSpec("amot_gate", P("amot", motion_gate=True), label="AMOT + Kalman gate in stage 1"),
        TrackerSpec("fairmot", P("fairmot"), label="FairMOT rules (preset fairmot)"),
    ]


# ----------------------------------------------------------------------------- oracle data

@dataclass
class OracleSeq:
    bench: BenchSeq
    gt_frames: list[Gt]
    options: SceneOptions
    visibility: dict[tuple[int, int], float]       # (frame, id) -> visibility


def oracle_sequences(args: argparse.Namespace) -> list[OracleSeq]:
    out = []
    for split in common.args_splits(args):
        cfg = get_preset(split.preset)
        for k in range(split.num_seqs):
            seed = sequence_seed(split.seed, k)
            scene = SyntheticScene(cfg, seed, SIZE_WH, 30.0)
            frames = [scene.next_frame(render=False) for _ in range(split.frames)]
            gt = MotTable.concat([gt_rows(f, cfg.min_visibility) for f in frames])
            rng = np.random.default_rng(seed + 17)
            gts, missing, scores, vis = [], set(), {}, {}
            for f in frames:
                keep = f.visibility >= args.map_vis
                gts.append(Gt(f.frame, f.ids[keep].astype(np.int64),
                              f.boxes_xywh[keep].astype(np.float64), f.classes[keep].astype(np.int32)))
                for oid, v in zip(f.ids[keep].tolist(), f.visibility[keep].tolist()):
                    p = (1 - args.miss) * min(1.0, max(0.0, (v - args.map_vis) / 0.35))
                    if rng.random() >= p:
                        missing.add((f.frame, oid))
                    scores[(f.frame, oid)] = 0.2 + 0.75 * v * float(rng.uniform(0.7, 1.0))
                vis.update({(f.frame, int(i)): float(v) for i, v in zip(f.ids, f.visibility)})
            ids = sorted({int(i) for g in gts for i in g.ids})
            chosen = rng.permutation(ids)[: len(ids) // 10 * 2]
            opt = SceneOptions(dim=args.dim, size_wh=SIZE_WH, box_noise_px=0.5, box_noise_rel=0.04,
                               emb_noise=args.emb_noise, lookalikes=list(zip(chosen[0::2], chosen[1::2])),
                               lookalike_cos=0.9, missing=missing, scores=scores,
                               clutter_per_frame=args.clutter, clutter_score=(0.15, 0.6), seed=seed)
            name = f"oracle-{split.preset}-s{split.seed}-{k:02d}"
            out.append(OracleSeq(BenchSeq(split.name, name, Path(name), gt, split.frames, 30.0),
                                 gts, opt, vis))
    return out


# ----------------------------------------------------------------------------- recording sink

@dataclass
class FrameRecord:
    """Per output row of one frame: how the tracker produced it."""

    stage: np.ndarray           # (M,) Track.last_stage
    continued: np.ndarray       # (M,) bool
    det_row: np.ndarray         # (M,) matched detection row (-1 when continued / none)
    reactivated: np.ndarray     # (M,) bool: was Lost before this frame
    jump_px: np.ndarray         # (M,) matched det centre - predicted centre (px; NaN if none)


class RecordingSink(TrackerSink):
    """A TrackerSink that also records, per output box, the stage and detection behind it."""

    def __init__(self, spec: TrackerSpec) -> None:
        super().__init__(spec)
        self.records: dict[str, list[FrameRecord]] = {}
        self._seq = ""

    def begin(self, seq: BenchSeq) -> None:
        super().begin(seq)
        self._seq = seq.name
        self.records[seq.name] = []

    def frame(self, number: int, dets: Detections, reid: ReidFrame, image_hw: tuple[int, int]) -> None:
        trk = self._tracker
        before = {t.track_id: (t.state, t.is_activated, t.mean.copy()) for t in trk.tracks}
        super().frame(number, dets, reid, image_hw)
        ids = self._rows[-1][1]
        by_id = {t.track_id: t for t in trk.tracks}
        b = dets.boxes_xyxy.astype(np.float64)
        centres = (b[:, :2] + b[:, 2:]) / 2
        m = len(ids)
        rec = FrameRecord(np.zeros(m, int), np.zeros(m, bool), np.full(m, -1), np.zeros(m, bool),
                          np.full(m, np.nan))
        for k, tid in enumerate(ids.tolist()):
            t = by_id[tid]
            rec.stage[k], rec.continued[k] = t.last_stage, t.continued
            prev = before.get(tid)
            rec.reactivated[k] = prev is not None and prev[0] == TrackState.Lost
            if t.continued or not len(centres):
                continue
            d = np.linalg.norm(centres - t.last_center_px, axis=1)
            rec.det_row[k] = int(np.argmin(d))
            if prev is not None:
                mean = prev[2]
                pred = mean[:2] + (mean[4:6] if prev[1] else 0.0)   # unconfirmed: no predict
                rec.jump_px[k] = float(np.linalg.norm(centres[rec.det_row[k]] - pred))
        self.records[self._seq].append(rec)


# ----------------------------------------------------------------------------- attribution

def clear_fp_rows(gt: MotTable, pred: MotTable) -> np.ndarray:
    """(len(pred),) bool: the prediction rows CLEAR counts as FP under the VisDrone rules
    (predictions inside ignored regions are not counted at all)."""
    regions = gt.select(np.isin(gt.classes, VISDRONE_IGNORED))
    g = gt.select(~np.isin(gt.classes, VISDRONE_IGNORED) & (np.trunc(gt.scores) != 0))
    g = g.select(~inside_ignored(g, regions))
    counted = ~inside_ignored(pred, regions)
    fp = np.zeros(len(pred), bool)
    for cid in VISDRONE_EVAL_IDS.values():
        p_rows = np.flatnonzero(counted & (pred.classes == cid))
        gc = g.select(g.classes == cid)
        prev: dict[int, int] = {}
        for t in range(1, int(max(pred.frames.max(initial=0), gt.frames.max())) + 1):
            pr = p_rows[pred.frames[p_rows] == t]
            gr = np.flatnonzero(gc.frames == t)
            if len(pr) == 0 or len(gr) == 0:      # CLEAR keeps ``prev`` over such frames
                fp[pr] = True
                continue
            sim = box_iou(gc.boxes_xywh[gr], pred.boxes_xywh[pr])
            cont = np.array([[prev.get(int(gc.ids[i])) == int(pred.ids[j]) for j in pr] for i in gr])
            score = 1000 * cont + sim
            score[sim < 0.5 - EPS] = 0
            rows, cols = linear_sum_assignment(-score)
            keep = score[rows, cols] > EPS
            matched = set(cols[keep].tolist())
            fp[pr[[j for j in range(len(pr)) if j not in matched]]] = True
            prev = {int(gc.ids[gr[r]]): int(pred.ids[pr[c]]) for r, c in zip(rows[keep], cols[keep])}
    return fp


def attribute(seq: OracleSeq, table: MotTable, records: list[FrameRecord],
              det_info: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """Counts of FP rows per category (and box_off per stage), and all rows per stage."""
    fp = clear_fp_rows(seq.bench.gt, table)
    cats = dict.fromkeys(CATEGORIES, 0)
    off_by_stage: dict[str, int] = {}
    off_reactivated = off_jump = off_size = mtc_border = 0
    outputs_by_stage: dict[str, int] = {}
    gt_by_frame = {g.frame: g for g in seq.gt_frames}
    row = 0
    for frame, (rec, (boxes, det_ids)) in enumerate(zip(records, det_info), start=1):
        m = len(rec.stage)
        for k in range(m):
            st = "MTC" if rec.continued[k] else STAGE_NAMES.get(int(rec.stage[k]), "?")
            outputs_by_stage[st] = outputs_by_stage.get(st, 0) + 1
            if not fp[row + k]:
                continue
            xywh = table.boxes_xywh[row + k]
            if rec.continued[k]:
                cats["mtc"] += 1
                # the released AMOT code removes an MTC candidate whose box crosses the image
                # border by 3 px; ours only when the box centre has left the image
                w_img, h_img = SIZE_WH
                mtc_border += bool(xywh[0] <= -3 or xywh[1] <= -3 or xywh[0] + xywh[2] >= w_img + 3
                                   or xywh[1] + xywh[3] >= h_img + 3)
                continue
            d = rec.det_row[k]
            oid = int(det_ids[d])
            if oid < 0:
                cats["clutter"] += 1
                continue
            g = gt_by_frame[frame]
            gi = int(np.flatnonzero(g.ids == oid)[0])
            x, y, w, h = g.boxes_xywh[gi]
            gt_xyxy = np.array([[x, y, x + w, y + h]])
            out_xyxy = np.r_[xywh[:2], xywh[:2] + xywh[2:]][None]
            if seq.visibility[(frame, oid)] < 0.25:
                cats["unevaluated"] += 1
            elif iou_matrix(boxes[d:d + 1], gt_xyxy)[0, 0] < 0.5:
                cats["noisy_det"] += 1
            elif iou_matrix(out_xyxy, gt_xyxy)[0, 0] >= 0.5:
                cats["second_track"] += 1
            else:
                cats["box_off"] += 1
                off_by_stage[st] = off_by_stage.get(st, 0) + 1
                off_reactivated += bool(rec.reactivated[k])
                off_jump += bool(rec.jump_px[k] > 20.0)
                # the box's size alone (re-centred on the object) already misses IoU 0.5
                half = (out_xyxy[0, 2:] - out_xyxy[0, :2]) / 2
                centre = (gt_xyxy[0, :2] + gt_xyxy[0, 2:]) / 2
                recentred = np.r_[centre - half, centre + half][None]
                off_size += bool(iou_matrix(recentred, gt_xyxy)[0, 0] < 0.5)
        row += m
    return {"fp_rows": int(fp.sum()), "categories": cats, "box_off_by_stage": off_by_stage,
            "box_off_reactivated": off_reactivated, "box_off_jump_over_20px": off_jump,
            "box_off_by_size": off_size, "mtc_across_border": mtc_border,
            "outputs_by_stage": outputs_by_stage}


def _merge(parts: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for p in parts:
        for k, v in p.items():
            if isinstance(v, dict):
                out[k] = _merge([out.get(k, {}), v]) if k in out else dict(v)
            else:
                out[k] = out.get(k, 0) + v
    return out


# ----------------------------------------------------------------------------- main

def run(args: argparse.Namespace) -> dict[str, Any]:
    seqs = oracle_sequences(args)
    sinks = [RecordingSink(s) for s in specs()]
    det_info: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    t0 = time.perf_counter()
    for seq in seqs:
        for s in sinks:
            s.begin(seq.bench)
        det_info[seq.bench.name] = []
        for sf in iter_scene(seq.gt_frames, seq.options):
            for s in sinks:
                s.frame(sf.gt.frame, sf.dets, sf.reid, (SIZE_WH[1], SIZE_WH[0]))
            det_info[seq.bench.name].append((sf.dets.boxes_xyxy.astype(np.float64), sf.det_gt_ids))
        for s in sinks:
            s.end(seq.bench)
        print(f"  {seq.bench.name}: {seq.bench.num_frames} frames, {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)
    benches = [s.bench for s in seqs]
    results: dict[str, Any] = {}
    for sink in sinks:
        spec = sink.run.spec
        res = common.evaluate_run(benches, spec, sink.run)
        per_split: dict[str, list[dict[str, Any]]] = {}
        for seq in seqs:
            a = attribute(seq, sink.run.tables[seq.bench.name], sink.records[seq.bench.name],
                          det_info[seq.bench.name])
            per_split.setdefault(seq.bench.split, []).append(a)
        res["fp_sources"] = {split: _merge(parts) for split, parts in per_split.items()}
        for split, a in res["fp_sources"].items():
            clr = res["metrics"][split][common.COMBINED]["CLR_FP"]
            if a["fp_rows"] != clr:
                raise RuntimeError(f"{spec.name} {split}: attributed {a['fp_rows']} FPs, CLEAR {clr}")
        results[spec.name] = res
    return {"seqs": [s.bench.name for s in seqs], "results": results}


def markdown(payload: dict[str, Any], args: argparse.Namespace) -> str:
    lines = common.header_lines("False-positive sources (oracle detector, good embedding)", payload)
    lines += [f"Oracle: miss {args.miss}, map visibility >= {args.map_vis}, clutter {args.clutter}"
              f"/frame, embedding dim {args.dim}, noise {args.emb_noise}; scenes of the fixed split "
              f"({', '.join(args.splits)}, {args.num_seqs} x {args.frames} frames). Synthetic data.", ""]
    res = payload["results"]
    for split in args.splits:
        head = ["", "HOTA", "IDF1", "MOTA", "IDs", "FP", "FN", *[c for c in CATEGORIES]]
        body = []
        for name, r in res.items():
            m = r["metrics"][split][common.COMBINED]
            cats = r["fp_sources"][split]["categories"]
            body.append([r["label"], *[common.fmt_cell(m[k], k) for k in ("HOTA", "IDF1", "MOTA")],
                         m["IDSW"], m["CLR_FP"], m["CLR_FN"], *[cats[c] for c in CATEGORIES]])
        lines += [f"### `{split}`: metrics and FP categories", "", common.markdown_table(head, body), ""]
        head = ["", "box_off by stage", "of which re-found Lost", "of which jump > 20 px",
                "of which the size alone fails IoU 0.5", "mtc FPs 3 px across the border",
                "outputs by stage"]
        body = [[r["label"], _fmt(r["fp_sources"][split]["box_off_by_stage"]),
                 r["fp_sources"][split]["box_off_reactivated"],
                 r["fp_sources"][split]["box_off_jump_over_20px"],
                 r["fp_sources"][split]["box_off_by_size"],
                 r["fp_sources"][split]["mtc_across_border"],
                 _fmt(r["fp_sources"][split]["outputs_by_stage"])] for r in res.values()]
        lines += [common.markdown_table(head, body), ""]
    lines += ["Categories: " + "; ".join(f"`{k}` = {v}" for k, v in CATEGORIES.items()) + "."]
    return "\n".join(lines)


def _fmt(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(d.items()))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--num-seqs", type=int, default=10)
    ap.add_argument("--splits", nargs="+", default=["uav", "hard"], choices=["uav", "hard"])
    ap.add_argument("--miss", type=float, default=0.08, help="base detection miss rate")
    ap.add_argument("--map-vis", type=float, default=0.15, help="visibility to be in the map / detectable")
    ap.add_argument("--clutter", type=float, default=3.0, help="false detections per frame")
    ap.add_argument("--dim", type=int, default=32, help="embedding dimension")
    ap.add_argument("--emb-noise", type=float, default=0.05, help="per-frame embedding noise")
    ap.add_argument("--out", default=str(common.RESULTS_DIR))
    common.add_blas_arg(ap)
    args = ap.parse_args(argv)
    common.ensure_blas_threads(args.blas_threads)
    out = run(args)
    payload = {"benchmark": NAME, "command": common.command_line(), "machine": common.machine_info(),
               "oracle": {k: getattr(args, k) for k in ("miss", "map_vis", "clutter", "dim", "emb_noise")},
               **out}
    for r in payload["results"].values():
        r.pop("step_ms", None)
    common.write_results(args.out, NAME, payload, markdown(payload, args))


if __name__ == "__main__":
    main()
