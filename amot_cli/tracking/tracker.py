"""The AMOT tracker: per-class three-stage BYTE association with the AMC cost, then MTC.

Per frame (``Tracker.update``): expire old Lost tracks; Kalman-predict all tracks at once;
one response matmul per direction for all classes (forward: track queries over E^t;
backward: high-detection embeddings over E^{t-1}, kept from the previous call); then per
class: stage 1 (C_uni or C_App) -> stage 2 (1 - IoU, high) -> stage 3 (1 - IoU, low) ->
unconfirmed; then MTC on the unmatched Tracked tracks of all classes, one batched Kalman
correction of every match, new tracks, duplicate removal. IDs come from a counter owned by
the instance, unique across classes.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from amot_cli.detections import Detections, ReidFrame
from amot_cli.tracking import costs, kalman
from amot_cli.tracking.config import TrackerConfig
from amot_cli.tracking.mtc import CONTINUE, REMOVE, mtc_decide
from amot_cli.tracking.response import Peaks, response_peaks
from amot_cli.tracking.track import Track, TrackState

Idx = NDArray[np.intp]
STEPS = ("kalman", "responses", "costs", "lapjv", "mtc", "bookkeeping")


@dataclass
class TrackedObjects:
    """Confirmed Tracked tracks output for one frame (M rows).

    ids (M,) int64 (>= 1), boxes_xyxy (M, 4) float32 image px (Kalman boxes), scores (M,)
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
    sequences. ``last_timings`` holds the seconds spent per step (``STEPS``) last frame."""

    def __init__(self, config: TrackerConfig | None = None, frame_rate: float = 30.0) -> None:
        self.config = config if config is not None else TrackerConfig()
        self.frame_rate = float(frame_rate)
        self.max_time_lost = self.config.max_time_lost(self.frame_rate)
        self.last_timings: dict[str, float] = {}
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.frame_id = 0
        self._next_id = 1
        self._prev_reid: ReidFrame | None = None

    # ------------------------------------------------------------------ the frame
    def update(self, detections: Detections, reid: ReidFrame | None,
               image_hw: tuple[int, int] | None = None) -> TrackedObjects:
        cfg, self.frame_id = self.config, self.frame_id + 1
        self.last_timings = dict.fromkeys(STEPS, 0.0)
        with self._clock("bookkeeping"):
            self.tracks = [t for t in self.tracks if not self._expired(t)]
        f = self._stack(detections, reid)
        classes = np.unique(np.concatenate([f.t_cls, detections.classes.astype(np.int32)]))
        per_class = [self._associate_class(f, int(c)) for c in classes]
        matches, left_tracked, left_unconf, new = (
            np.concatenate([p[k] for p in per_class] or [np.zeros(0, np.intp)]).astype(np.intp)
            for k in range(4))
        self._continue_or_lose(f, left_tracked, reid, image_hw)
        with self._clock("kalman"):
            self._apply_matches(f, matches.reshape(-1, 2))
        with self._clock("bookkeeping"):
            for k in left_unconf:
                f.tracks[k].mark_removed()
            self._start_tracks(detections, new)
            self._remove_duplicates()
            self._prev_reid = reid
            return self._outputs()

    def _associate_class(self, f: _Frame, cls: int) -> tuple[Idx, Idx, Idx, Idx]:
        """Stages 1-3 + unconfirmed for one class. Returns (matches (K, 2) track/det rows,
        unmatched confirmed Tracked tracks, unmatched unconfirmed tracks, new-track dets)."""
        cfg, score = self.config, f.dets.scores
        trk = np.flatnonzero(f.t_cls == cls)
        det = np.flatnonzero(f.dets.classes == cls)
        high = det[score[det] > cfg.high_thresh]
        low_thr = cfg.low_thresh_for(cls)
        low = det[(score[det] > low_thr) & (score[det] <= cfg.high_thresh)] \
            if low_thr is not None else det[:0]
        m1, trk_left, high = self._match(f, self._stage1_cost, trk[f.t_activated[trk]], high,
                                         cfg.stage1_thresh)
        m2, trk_left, high = self._match(f, self._iou_cost, trk_left, high, cfg.stage2_thresh)
        tracked = trk_left[f.t_state[trk_left] == TrackState.Tracked]
        m3, tracked, _ = self._match(f, self._iou_cost, tracked, low, cfg.stage3_thresh)
        m4, unconf, high = self._match(f, self._unconfirmed_cost, trk[~f.t_activated[trk]],
                                       high, cfg.unconfirmed_thresh)
        new = high[score[high] >= cfg.new_track_thresh]
        return np.concatenate([m1, m2, m3, m4]), tracked, unconf, new

    # ------------------------------------------------------------------ costs
    def _stage1_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        cfg = self.config
        c_app = costs.appearance_cost(f.t_smooth[r], f.dets.embeddings[c])
        c_amc = self._amc(f, r, c)
        if not cfg.appearance:     # no appearance map (TrackerConfig.motion_only): 1 - IoU
            cost = self._iou_cost(f, r, c)
        elif c_amc is None:        # AMC off / no map: the baseline's C_App
            cost = c_app
        else:
            cost = costs.unified_cost(self._iou_cost(f, r, c), c_app, c_amc, cfg.cost_form)
        if cfg.motion_gate:
            d2 = kalman.gating_distance(f.means[r], f.covs[r],
                                        kalman.xyxy_to_xyah(f.dets.boxes_xyxy[c]))
            cost = costs.fuse_motion(cost, d2)
        return cost

    def _iou_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        return 1.0 - costs.iou_matrix(f.t_boxes[r], f.dets.boxes_xyxy[c])

    def _unconfirmed_cost(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64]:
        return costs.unconfirmed_cost(self._iou_cost(f, r, c), self._amc(f, r, c))

    def _amc(self, f: _Frame, r: Idx, c: Idx) -> NDArray[np.float64] | None:
        """C_AMC (tracks r, dets c) from the directions available this frame, else None."""
        d_f = None if f.fwd is None else costs.pairwise_distance(f.fwd.centers_px[r],
                                                                 f.d_centers[c])
        d_b = None if f.bwd_px is None else costs.pairwise_distance(f.bwd_px[c], f.t_otrk[r])
        if d_f is None and d_b is None:
            return None
        return costs.amc_cost(d_f, d_b, self.config.sigma)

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
            means[state != TrackState.Tracked, 7] = 0.0   # ByteTrack: freeze dh when lost
            means, covs = kalman.predict(means, covs)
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
            fwd = response_peaks(queries, reid) if use_f and tracks else (
                Peaks.empty() if use_f else None)
            bwd_px = None
            if use_b:
                bwd_px = np.full((len(dets), 2), np.nan, np.float32)
                high = np.flatnonzero(dets.scores > cfg.high_thresh)
                bwd_px[high] = response_peaks(dets.embeddings[high], self._prev_reid).centers_px
        for t, m, c in zip(tracks, means, covs):
            t.mean, t.cov = m, c
        return _Frame(tracks, means, covs, t_boxes, np.array([t.cls for t in tracks], np.int32),
                      state, np.array([t.is_activated for t in tracks], bool), smooth, t_otrk,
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
                peaks = f.fwd.centers_px[cand] if f.fwd is not None else response_peaks(
                    np.stack([f.tracks[k].curr_emb for k in cand]), reid).centers_px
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
        """One batched Kalman correction for every match of the frame, then per-track state."""
        if len(pairs) == 0:
            return
        ti, di = pairs[:, 0], pairs[:, 1]
        z = kalman.xyxy_to_xyah(f.dets.boxes_xyxy[di])
        means, covs = kalman.update(f.means[ti], f.covs[ti], z)
        emb, score = f.dets.embeddings, f.dets.scores
        for k, (t, d) in enumerate(zip(ti, di)):
            f.tracks[t].apply_match(means[k], covs[k], score[d], emb[d], f.d_centers[d],
                                    self.frame_id, self.config.ema_alpha)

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
                                     self.config.mtc_buffer_size))
            self._next_id += 1

    def _remove_duplicates(self) -> None:
        """Tracked vs Lost of the same class with 1 - IoU < duplicate_thresh: the one that
        has lived longer (frame_id - start_frame) stays, the other is dropped."""
        self.tracks = [t for t in self.tracks if t.state != TrackState.Removed]
        tracked = [t for t in self.tracks if t.state == TrackState.Tracked]
        lost = [t for t in self.tracks if t.state == TrackState.Lost]
        if not tracked or not lost:
            return
        dist = 1.0 - costs.iou_matrix(np.stack([t.box_xyxy for t in tracked]),
                                      np.stack([t.box_xyxy for t in lost]))
        same = np.array([t.cls for t in tracked])[:, None] == np.array([t.cls for t in lost])
        drop: set[int] = set()
        for p, q in zip(*np.nonzero((dist < self.config.duplicate_thresh) & same)):
            a, b = tracked[p], lost[q]
            older_a = self.frame_id - a.start_frame > self.frame_id - b.start_frame
            drop.add(id(b) if older_a else id(a))
        self.tracks = [t for t in self.tracks if id(t) not in drop]

    def _expired(self, t: Track) -> bool:
        return t.state == TrackState.Lost and self.frame_id - t.frame_id > self.max_time_lost

    def _outputs(self) -> TrackedObjects:
        out = [t for t in self.tracks if t.state == TrackState.Tracked and t.is_activated]
        boxes = np.array([t.box_xyxy for t in out], np.float32).reshape(-1, 4)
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
