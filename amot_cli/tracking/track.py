"""One track's state. Kalman algebra lives in ``kalman.py`` and runs on stacked tracks.

Lifecycle (ByteTrack/FairMOT): a new track starts Tracked but unconfirmed
(``is_activated`` False, except on the tracker's first frame); one more match confirms it.
Unmatched confirmed Tracked tracks become Lost (or are continued by MTC); Lost tracks come
back on a match (re-activation) or are Removed after the buffer; unmatched unconfirmed
tracks are Removed at once.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray


#: ``Track.last_stage``: how the track got its box on its last update (diagnostics).
STAGE_NEW, STAGE_MTC, STAGE_1, STAGE_2, STAGE_3, STAGE_UNCONFIRMED = -1, 0, 1, 2, 3, 4


class TrackState:
    """Track states as plain ints (not an IntEnum: comparing and stacking enum members in
    the per-frame NumPy code costs a dunder-attribute probe of the enum class each time)."""

    New = 0
    Tracked = 1
    Lost = 2
    Removed = 3


class Track:
    """State of one object.

    mean (8,), cov (8, 8): Kalman state, xyah + velocities (image px, px/frame).
    smooth_emb (D,): EMA of matched embeddings (alpha * old + (1 - alpha) * new, L2-normalised).
    curr_emb (D,): the embedding of the last matched detection (e^{t-1} of SPEC §5).
    last_center_px (2,): centre of the last matched (or MTC-continued) box, image px (O_trk).
    history: FIFO of frame indices on which the track was updated (MTC state buffer).
    frame_id: last frame it was updated on (matched or continued); start_frame: first frame.
    expired: it outlived the Lost buffer once (FairMOT's removed list, ``Tracker._expire``);
    it is dropped the next time it is Lost at the end of a frame.
    last_stage: ``STAGE_*`` of its last update (new, MTC continuation, association stage).
    det_box_xyxy (4,): box of the last detection it was started or matched with, image px.
    """

    __slots__ = ("track_id", "cls", "state", "is_activated", "mean", "cov", "score",
                 "smooth_emb", "curr_emb", "last_center_px", "history", "frame_id",
                 "start_frame", "tracklet_len", "continued", "expired", "last_stage",
                 "det_box_xyxy")

    def __init__(self, track_id: int, cls: int, mean: NDArray[np.float64],
                 cov: NDArray[np.float64], score: float, emb: NDArray[np.float32],
                 center_px: NDArray[np.floating], frame_id: int, activated: bool,
                 buffer_size: int, det_box_xyxy: NDArray[np.floating] | None = None) -> None:
        self.track_id = track_id
        self.cls = int(cls)
        self.state = TrackState.Tracked
        self.is_activated = activated
        self.mean = mean
        self.cov = cov
        self.score = float(score)
        self.curr_emb = np.asarray(emb, dtype=np.float32)
        self.smooth_emb = self.curr_emb.copy()
        self.last_center_px = np.asarray(center_px, dtype=np.float64)
        self.history: deque[int] = deque([frame_id], maxlen=buffer_size)
        self.frame_id = frame_id
        self.start_frame = frame_id
        self.tracklet_len = 0
        self.continued = False
        self.expired = False
        self.last_stage = STAGE_NEW
        self.det_box_xyxy = (np.asarray(det_box_xyxy, dtype=np.float64) if det_box_xyxy is not None
                             else self.box_xyxy)

    # ------------------------------------------------------------------ queries
    @property
    def query_emb(self) -> NDArray[np.float32]:
        """Forward AMC query: current feature if Tracked, smoothed feature if Lost."""
        return self.curr_emb if self.state == TrackState.Tracked else self.smooth_emb

    @property
    def box_xyxy(self) -> NDArray[np.float64]:
        """Kalman box (4,) x1 y1 x2 y2 image px."""
        cx, cy, a, h = self.mean[:4].tolist()      # Python floats: the same float64 arithmetic
        w = a * h
        return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])

    def is_mtc_candidate(self, frame_id: int, min_history: int, consecutive: int) -> bool:
        """Updated on the previous frame, >= min_history buffer entries, last ``consecutive``
        entries on consecutive frames (SPEC §5)."""
        h = self.history
        if len(h) < max(min_history, consecutive) or h[-1] != frame_id - 1:
            return False
        return all(h[-k] - h[-k - 1] == 1 for k in range(1, consecutive))

    # ----------------------------------------------------------------- updates
    def apply_match(self, mean: NDArray[np.float64], cov: NDArray[np.float64], score: float,
                    emb: NDArray[np.float32], center_px: NDArray[np.floating], frame_id: int,
                    alpha: float, stage: int = STAGE_1,
                    det_box_xyxy: NDArray[np.floating] | None = None) -> None:
        """Kalman-corrected state + detection: update (Tracked) or re-activate (Lost)."""
        reactivated = self.state != TrackState.Tracked
        self.mean, self.cov = mean, cov
        self.score = float(score)
        self.update_embedding(emb, alpha)
        self.last_center_px = np.asarray(center_px, dtype=np.float64)
        self.history.append(frame_id)
        self.frame_id = frame_id
        self.tracklet_len = 0 if reactivated else self.tracklet_len + 1
        self.state = TrackState.Tracked
        self.is_activated = True
        self.continued = False
        self.last_stage = stage
        self.det_box_xyxy = (np.asarray(det_box_xyxy, dtype=np.float64) if det_box_xyxy is not None
                             else self.box_xyxy)

    def apply_continuation(self, frame_id: int) -> None:
        """MTC: stays Tracked on its Kalman prediction (no measurement update, no new
        embedding); the frame enters the state buffer and O_trk moves to the Kalman centre."""
        self.history.append(frame_id)
        self.frame_id = frame_id
        self.last_center_px = self.mean[:2].astype(np.float64).copy()
        self.continued = True
        self.last_stage = STAGE_MTC

    def update_embedding(self, emb: NDArray[np.float32], alpha: float) -> None:
        e = np.asarray(emb, dtype=np.float32)
        self.curr_emb = e
        s = alpha * self.smooth_emb + (1.0 - alpha) * e
        norm = math.sqrt(float(s.dot(s))) if s.dtype == np.float64 else float(np.sqrt(s.dot(s)))
        self.smooth_emb = (s / max(norm, 1e-12)).astype(np.float32)   # = np.linalg.norm(s)

    def mark_lost(self) -> None:
        self.state = TrackState.Lost
        self.continued = False

    def mark_removed(self) -> None:
        self.state = TrackState.Removed
        self.continued = False
