"""The AMOT tracker: per-class three-stage BYTE association with the AMC cost, then MTC.

Per frame (``Tracker.update``): Kalman-predict the confirmed tracks at once (unconfirmed
ones are not predicted, as in FairMOT/ByteTrack); one response matmul per direction for all
classes (forward: track queries over E^t; backward: high-detection embeddings over E^{t-1},
kept from the previous call); then per class (or in one pool, ``per_class=False``): stage 1
(C_uni or C_App) -> stage 2 (1 - IoU, high) -> stage 3 (1 - IoU, low) -> unconfirmed; then
MTC on the unmatched Tracked tracks of all classes, one batched Kalman correction of every
match, removal of unmatched unconfirmed and expired Lost tracks, new tracks, duplicate
removal -- FairMOT's order. IDs come from a counter owned by the instance, unique across
classes.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import Detections, ReidFrame, check_frame_inputs
from amot_cli.tracking import costs, kalman
from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.mtc import CONTINUE, REMOVE, mtc_decide
from amot_cli.tracking.response import Peaks, ResponseEngine
from amot_cli.tracking.track import (STAGE_1, STAGE_2, STAGE_3, STAGE_UNCONFIRMED, Track,
                                     TrackState)

Idx = NDArray[np.intp]
STEPS = ("kalman", "responses", "costs", "lapjv", "mtc", "bookkeeping")


@dataclass
class TrackedObjects:
    """Confirmed Tracked tracks output for one frame (M rows).

    ids (M,) int64 (>= 1), boxes_xyxy (M, 4) float32 image px (the matched detection's box,
    or the Kalman box: ``TrackerConfig.output_box``; MTC-continued: Kalman), scores (M,)
    float32 (last matched detection score), classes (M,) int32 VisDrone ids,
    is_continued (M,) bool: True where the box is an MTC-propagated Kalman prediction.
    """

    ids: NDArray[np.int64]
    boxes_xyxy: NDArray[np.float32]
    scores: NDArray[np.float32]
    classes: NDArray[np.int32]
    is_continued: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass
class _Frame:
    """Stacked per-frame arrays: T live tracks (rows) and N detections (columns)."""

    tracks: list[Track]
    means: NDArray[np.float64]           # (T, 8) predicted
    covs: NDArray[np.float64]            # (T, 8, 8)
    t_boxes: NDArray[np.float64]         # (T, 4) predicted boxes, image px
    t_cls: NDArray[np.int32]
    t_state: NDArray[np.int8]
    t_activated: NDArray[np.bool_]
    t_smooth: NDArray[np.float32]        # (T, D)
    t_otrk: NDArray[np.float64]          # (T, 2) O_trk image px
    dets: Detections
    d_centers: NDArray[np.float64]       # (N, 2) O_det image px
    fwd: Peaks | None                    # peaks of all T track queries over E^t
    bwd_px: NDArray[np.float32] | None   # (N, 2) peaks over E^{t-1} (NaN for non-high dets)


class Tracker:
    """Online multi-class tracker. ``update`` once per frame, in order; ``reset`` between
    sequences. ``last_timings`` holds the seconds spent per step (``STEPS``) last frame;
    ``stage1_observer``, when set, is called with every stage-1 cost matrix and its terms
    (``costs.Stage1Costs``; diagnostics such as benchmarks/id_switches.py).

    config: thresholds (default ``TrackerConfig()``, the paper's); frame_rate: of the frames fed
    (scales the Lost-track buffer); response_method: "auto", "dense" or "pruned" -- how the AMC /
    MTC response peaks are computed (speed only, identical results; ``response.ResponseEngine``).
    """

    def __init__(self, config: TrackerConfig | None = None, frame_rate: float = 30.0,
                 response_method: str = "auto") -> None:
        self.config = config if config is not None else TrackerConfig()
        if not isinstance(self.config, TrackerConfig):
            raise ValueError(f"config: expected a TrackerConfig, got {type(self.config).__name__}")
        self.responses = ResponseEngine(response_method)
        self.frame_rate = float(frame_rate)
        self.max_time_lost = self.config.max_time_lost(self.frame_rate)
        self.last_timings: dict[str, float] = {}
        #: called with each frame's ``costs.Stage1Costs`` (per class group) when set
        self.stage1_observer: Callable[[costs.Stage1Costs], None] | None = None
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.frame_id = 0
        self._next_id = 1
        self._prev_reid: ReidFrame | None = None

    # ------------------------------------------------------------------ the frame
    def update(self, detections: Detections, reid: ReidFrame | None = None,
               image_hw: tuple[int, int] | None = None) -> TrackedObjects:
        """Track one frame: N detections (and this frame's ReID map for AMC / MTC; None:
        appearance of the detections only) -> the confirmed tracks' boxes on this frame.

        image_hw: (H, W) of the frame in pixels; MTC then removes tracks whose predicted box
        centre leaves the image. Inputs are checked (``ValueError`` naming the field).
        """
        detections, image_hw = check_frame_inputs(
            detections, reid, image_hw, self.tracks[0].curr_emb.shape[0] if self.tracks else None)
        cfg, self.frame_id = self.config, self.frame_id + 1
        self.last_timings = dict.fromkeys(STEPS, 0.0)
        f = self._stack(detections, reid)
        d_cls = detections.classes.astype(np.int32)
        if cfg.per_class:
            classes = np.unique(np.concatenate([f.t_cls, d_cls]))
            groups = [(np.flatnonzero(f.t_cls == c), np.flatnonzero(d_cls == c)) for c in classes]
        else:
            groups = [(np.arange(len(f.tracks)), np.arange(len(detections)))]
        per_group = [self._associate(f, trk, det) for trk, det in groups]
        matches, left_tracked, left_unconf, new = (
            np.concatenate([p[k] for p in per_group] or [np.zeros(0, np.intp)]).astype(np.intp)
            for k in range(4))
        self._continue_or_lose(f, left_tracked, reid, image_hw)
        with self._clock("kalman"):
            self._apply_matches(f, matches.reshape(-1, 3))
        with self._clock("bookkeeping"):
            for k in left_unconf:
                f.tracks[k].mark_removed()
            self._expire(f.t_state == TrackState.Lost)
            self._start_tracks(detections, new)
            self._remove_duplicates()
            self._prev_reid = reid
            return self._outputs()

    def _associate(self, f: _Frame, trk: Idx, det: Idx) -> tuple[Idx, Idx, Idx, Idx]:
        """Stages 1-3 + unconfirmed for one group of track rows ``trk`` and detection rows
        ``det`` (one class, or everything with ``per_class=False``). Returns (matches (K, 3)
        track row, det row, ``track.STAGE_*`` code; unmatched confirmed Tracked tracks,
        unmatched unconfirmed tracks, new-track dets)."""
        cfg, score = self.config, f.dets.scores
        high = det[score[det] > cfg.high_thresh]
        low = det[:0]
        if cfg.byte_low_stage:
            low_thr = np.array([np.inf if (v := cfg.low_thresh_for(int(c))) is None else v
                                for c in f.dets.classes[det]], np.float64).reshape(-1)
            low = det[(score[det] > low_thr) & (score[det] <= cfg.high_thresh)]
        m1, trk_left, high = self._match(f, self._stage1_cost, trk[f.t_activated[trk]], high,
                                         cfg.stage1_thresh)
        tracked = trk_left[f.t_state[trk_left] == TrackState.Tracked]
        m2, trk_left, high = self._match(f, self._iou_cost, trk_left if cfg.stage2_lost
                                         else tracked, high, cfg.stage2_thresh)
        tracked = trk_left[f.t_state[trk_left] == TrackState.Tracked]
        m3, tracked, _ = self._match(f, self._iou_cost, tracked, low, cfg.stage3_thresh)
        m4, unconf, high = self._match(f, self._unconfirmed_cost, trk[~f.t_activated[trk]],
                                       high, cfg.unconfirmed_thresh)
        new = high[score[high] >= cfg.new_track_thresh]
        stages = np.concatenate([np.full(len(m), code) for m, code in (
            (m1, STAGE_1), (m2, STAGE_2), (m3, STAGE_3), (m4, STAGE_UNCONFIRMED))])
        return np.column_stack([np.concatenate([m1, m2, m3, m4]), stages]), tracked, unconf, new

    # ------------------------------------------------------------------ costs
    def _stage1_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        cfg, observer = self.config, self.stage1_observer
        c_app = costs.appearance_cost(f.t_smooth[r], f.dets.embeddings[c])
        d_f, d_b = self._amc_distances(f, r, c)
        c_amc = None if d_f is None and d_b is None else costs.amc_cost(d_f, d_b, cfg.sigma)
        need_iou = not cfg.appearance or c_amc is not None or observer is not None
        c_iou = self._iou_cost(f, r, c) if need_iou else None
        if not cfg.appearance:     # no appearance map (TrackerConfig.motion_only): 1 - IoU
            cost = c_iou
        elif c_amc is None:        # AMC off / no map: the baseline's C_App
            cost = c_app
        else:
            cost = costs.unified_cost(c_iou, c_app, c_amc, cfg.cost_form)
        if cfg.motion_gate:
            d2 = kalman.gating_distance(f.means[r], f.covs[r],
                                        kalman.xyxy_to_xyah(f.dets.boxes_xyxy[c]))
            cost = costs.fuse_motion(cost, d2)
        if observer is not None:
            observer(costs.Stage1Costs(
                self.frame_id, np.array([f.tracks[k].track_id for k in r], np.int64),
                f.t_state[r], f.dets.boxes_xyxy[c], c_app, c_iou, c_amc, d_f, d_b, cost))
        return cost

    def _iou_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        return 1.0 - self._iou(f.t_boxes[r], f.dets.boxes_xyxy[c])

    def _iou(self, a_xyxy: NDArray[np.floating], b_xyxy: NDArray[np.floating]
             ) -> NDArray[np.float64]:
        """(M, 4) x (N, 4) -> (M, N) IoU; ``iou_plus_one``: cython_bbox's w = x2 - x1 + 1
        convention, which is the continuous IoU of the boxes grown by 1 px right and down."""
        if not self.config.iou_plus_one:
            return costs.iou_matrix(a_xyxy, b_xyxy)
        grow = np.array([0.0, 0.0, 1.0, 1.0])
        return costs.iou_matrix(np.asarray(a_xyxy, np.float64).reshape(-1, 4) + grow,
                                np.asarray(b_xyxy, np.float64).reshape(-1, 4) + grow)

    def _unconfirmed_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        return costs.unconfirmed_cost(self._iou_cost(f, r, c), self._amc(f, r, c))

    def _amc(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64] | None:
        """C_AMC (tracks r, dets c) from the directions available this frame, else None."""
        d_f, d_b = self._amc_distances(f, r, c)
        if d_f is None and d_b is None:
            return None
        return costs.amc_cost(d_f, d_b, self.config.sigma)

    def _amc_distances(self, f: _Frame, r: Idx, c: Idx
                       ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """D_f (len(r), len(c)) and D_b (len(c), len(r)) in image px; None: direction off."""
        d_f = None if f.fwd is None else costs.pairwise_distance(f.fwd.centers_px[r],
                                                                 f.d_centers[c])
        d_b = None if f.bwd_px is None else costs.pairwise_distance(f.bwd_px[c], f.t_otrk[r])
        return d_f, d_b

    def _match(self, f: _Frame, cost_fn: Callable[[_Frame, Idx, Idx], NDArray[np.float64]],
               rows: Idx, cols: Idx, thresh: float) -> tuple[Idx, Idx, Idx]:
        """Hungarian on cost_fn(rows, cols); returns global (K, 2) pairs and the leftovers."""
        if len(rows) == 0 or len(cols) == 0:
            return np.zeros((0, 2), np.intp), rows, cols
        with self._clock("costs"):
            cost = cost_fn(f, rows, cols)
        with self._clock("lapjv"):
            m, ur, uc = costs.linear_assignment(cost, thresh)
        return np.stack([rows[m[:, 0]], cols[m[:, 1]]], axis=1), rows[ur], cols[uc]

    # ------------------------------------------------------------------ steps
    def _stack(self, dets: Detections, reid: ReidFrame | None) -> _Frame:
        """Predict all tracks (one vectorised Kalman step) and compute both response sets."""
        cfg, tracks = self.config, self.tracks
        dim = tracks[0].curr_emb.shape[0] if tracks else dets.embeddings.shape[1]
        with self._clock("kalman"):
            means = np.stack([t.mean for t in tracks]) if tracks else np.zeros((0, 8))
            covs = np.stack([t.cov for t in tracks]) if tracks else np.zeros((0, 8, 8))
            state = np.array([t.state for t in tracks], np.int8)
            activated = np.array([t.is_activated for t in tracks], bool)
            means[state != TrackState.Tracked, 7] = 0.0   # ByteTrack: freeze dh when lost
            # FairMOT/ByteTrack predict the confirmed pool only; unconfirmed tracks keep the
            # state of their last correction (and are corrected from it when matched)
            means[activated], covs[activated] = kalman.predict(means[activated], covs[activated])
            t_boxes = kalman.xyah_to_xyxy(means) if tracks else np.zeros((0, 4))
        with self._clock("bookkeeping"):
            t_otrk = np.array([t.last_center_px if s == TrackState.Tracked else m[:2]
                               for t, s, m in zip(tracks, state, means)]).reshape(-1, 2)
            queries = np.array([t.query_emb for t in tracks], np.float32).reshape(len(tracks), dim)
            smooth = np.array([t.smooth_emb for t in tracks], np.float32).reshape(len(tracks), dim)
            b = dets.boxes_xyxy.astype(np.float64)
            d_centers = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)
        with self._clock("responses"):
            use_f = cfg.amc and cfg.amc_direction != "backward" and reid is not None
            use_b = cfg.amc and cfg.amc_direction != "forward" and self._prev_reid is not None
            fwd = self.responses.peaks(queries, reid, hint_px=means[:, :2]) if use_f and tracks \
                else (Peaks.empty() if use_f else None)
            bwd_px = None
            if use_b:
                bwd_px = np.full((len(dets), 2), np.nan, np.float32)
                high = np.flatnonzero(dets.scores > cfg.high_thresh)
                bwd_px[high] = self.responses.peaks(dets.embeddings[high], self._prev_reid,
                                                    hint_px=d_centers[high]).centers_px
        for t, m, c in zip(tracks, means, covs):
            t.mean, t.cov = m, c
        return _Frame(tracks, means, covs, t_boxes, np.array([t.cls for t in tracks], np.int32),
                      state, activated, smooth, t_otrk,
                      dets, d_centers, fwd, bwd_px)

    def _continue_or_lose(self, f: _Frame, left: Idx, reid: ReidFrame | None,
                          image_hw: tuple[int, int] | None) -> None:
        """MTC on unmatched confirmed Tracked tracks (all classes at once); others -> Lost."""
        cfg = self.config
        with self._clock("mtc"):
            pos = np.array([i for i, k in enumerate(left) if f.tracks[k].is_mtc_candidate(
                self.frame_id, cfg.mtc_min_history, cfg.mtc_consecutive)], np.intp)
            cand = left[pos]
            outcome = np.zeros(len(left), np.int8)
            if cfg.mtc and reid is not None and len(cand):
                # the MTC query e^{t-1} is the forward AMC query: reuse its peak if computed
                peaks = f.fwd.centers_px[cand] if f.fwd is not None else self.responses.peaks(
                    np.stack([f.tracks[k].curr_emb for k in cand]), reid,
                    hint_px=f.means[cand, :2]).centers_px
                decided = mtc_decide(f.t_boxes[cand], peaks, f.dets.boxes_xyxy,
                                     cfg.mtc_lambda_px, cfg.mtc_overlap_iou, image_hw)
                outcome[pos] = decided
            for k, o in zip(left, outcome):
                t = f.tracks[k]
                if o == CONTINUE:
                    t.apply_continuation(self.frame_id)
                elif o == REMOVE:
                    t.mark_removed()
                else:
                    t.mark_lost()

    def _apply_matches(self, f: _Frame, pairs: Idx) -> None:
        """One batched Kalman correction for every match of the frame, then per-track state.
        pairs (K, 3): track row, detection row, stage code."""
        if len(pairs) == 0:
            return
        ti, di, stage = pairs[:, 0], pairs[:, 1], pairs[:, 2]
        z = kalman.xyxy_to_xyah(f.dets.boxes_xyxy[di])
        means, covs = kalman.update(f.means[ti], f.covs[ti], z)
        emb, score = f.dets.embeddings, f.dets.scores
        for k, (t, d) in enumerate(zip(ti, di)):
            f.tracks[t].apply_match(means[k], covs[k], score[d], emb[d], f.d_centers[d],
                                    self.frame_id, self.config.ema_alpha, int(stage[k]),
                                    f.dets.boxes_xyxy[d])

    def _start_tracks(self, dets: Detections, idx: Idx) -> None:
        if len(idx) == 0:
            return
        means, covs = kalman.initiate(kalman.xyxy_to_xyah(dets.boxes_xyxy[idx]))
        b = dets.boxes_xyxy[idx].astype(np.float64)
        centers = (b[:, :2] + b[:, 2:]) / 2
        for k, d in enumerate(idx):
            self.tracks.append(Track(self._next_id, int(dets.classes[d]), means[k], covs[k],
                                     float(dets.scores[d]), dets.embeddings[d], centers[k],
                                     self.frame_id, self.frame_id == 1,
                                     self.config.mtc_buffer_size, b[k]))
            self._next_id += 1

    def _expire(self, lost_before: NDArray[np.bool_]) -> None:
        """Lost-track expiry after association, with FairMOT/ByteTrack's list bookkeeping.

        lost_before (T,) bool: the frame's tracks that were Lost before it. There, a Lost
        track with frame_id - last update > max_time_lost is put on the removed list, but
        the Lost list is cleaned against that list *before* it is extended, so the track
        stays in the next frame's stage-1 pool; once on the removed list, a track that is
        Lost at the end of any later frame is dropped (a track re-found in that extra frame
        is thus dropped the next time it is lost). ``Track.expired`` is that removed-list
        mark."""
        for t in self.tracks:
            if t.state == TrackState.Lost and t.expired:
                t.mark_removed()
        for k in np.flatnonzero(lost_before):
            t = self.tracks[k]
            if t.state == TrackState.Lost and self.frame_id - t.frame_id > self.max_time_lost:
                t.expired = True

    def _remove_duplicates(self) -> None:
        """Tracked vs Lost (of the same class if ``per_class``) with 1 - IoU <
        duplicate_thresh: the one with the longer span from its start to its last update
        (``t.frame_id - t.start_frame``, FairMOT's ``remove_duplicate_stracks``) stays, the
        other is dropped; on a tie the Tracked one is dropped, as there."""
        self.tracks = [t for t in self.tracks if t.state != TrackState.Removed]
        tracked = [t for t in self.tracks if t.state == TrackState.Tracked]
        lost = [t for t in self.tracks if t.state == TrackState.Lost]
        if not tracked or not lost:
            return
        dist = 1.0 - self._iou(np.stack([t.box_xyxy for t in tracked]),
                               np.stack([t.box_xyxy for t in lost]))
        same = np.array([t.cls for t in tracked])[:, None] == np.array([t.cls for t in lost])
        if not self.config.per_class:
            same[:] = True
        drop: set[int] = set()
        for p, q in zip(*np.nonzero((dist < self.config.duplicate_thresh) & same)):
            a, b = tracked[p], lost[q]
            a_longer = a.frame_id - a.start_frame > b.frame_id - b.start_frame
            drop.add(id(b) if a_longer else id(a))
        self.tracks = [t for t in self.tracks if id(t) not in drop]

    def _outputs(self) -> TrackedObjects:
        out = [t for t in self.tracks if t.state == TrackState.Tracked and t.is_activated]
        kalman = self.config.output_box == "kalman"
        boxes = np.array([t.box_xyxy if kalman or t.continued else t.det_box_xyxy for t in out],
                         np.float32).reshape(-1, 4)
        return TrackedObjects(np.array([t.track_id for t in out], np.int64), boxes,
                              np.array([t.score for t in out], np.float32),
                              np.array([t.cls for t in out], np.int32),
                              np.array([t.continued for t in out], bool))

    @contextmanager
    def _clock(self, step: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.last_timings[step] += time.perf_counter() - t0
