"""A deliberately literal re-implementation of FairMOT's tracker loop, for equivalence tests.

Independent of ``amot_cli.tracking`` (it imports nothing from it): one ``STrack`` object per
track with its own Kalman state, per-track Kalman calls (``fairmot_kalman.py``), the ``joint_stracks`` / ``sub_stracks`` / ``remove_duplicate_stracks``
list bookkeeping and the ``JDETracker.update`` step order of FairMOT
(``src/lib/tracker/multitracker.py``, ``matching.py``):

1. keep detections with score > conf_thres (0.4);
2. stage 1: joint(confirmed Tracked, Lost), Kalman-predicted (dh frozen when not Tracked),
   ``embedding_distance`` (cosine, smoothed track feature vs detection feature, clipped at 0)
   through ``fuse_motion`` (inf where the squared Mahalanobis distance > chi2inv95[4] =
   9.4877, then 0.98 * cost + 0.02 * d^2), ``linear_assignment`` limit 0.4;
3. stage 2: the still-unmatched *Tracked* tracks vs the remaining detections by 1 - IoU
   (``cython_bbox``: w = x2 - x1 + 1), limit 0.5; unmatched ones become Lost;
4. unconfirmed tracks (not predicted) vs what is left by 1 - IoU, limit 0.7; unmatched
   unconfirmed tracks are removed;
5. new tracks from the rest with score >= det_thresh; confirmed at once on frame 1 only;
6. Lost tracks with frame_id - end_frame > max_time_lost (= int(frame_rate / 30 *
   track_buffer)) removed; list bookkeeping; duplicate removal (1 - IoU < 0.15, the one with
   the shorter frame_id - start_frame span goes; on a tie the Tracked one).

The list bookkeeping is kept in FairMOT's order on purpose: ``lost_stracks`` is cleaned
against ``removed_stracks`` *before* this frame's removals are appended, so an expired track
stays in the next frame's stage-1 pool, and a track re-found there is dropped the next time
it is lost (its id is on the removed list for good).

Track IDs come from a counter shared by every tracker built with the same ``IdCounter``
(FairMOT's ``BaseTrack._count`` is class-level, i.e. global), so one reference tracker per
class run in class order gives IDs unique across classes.

``counts`` tallies the events each path produced, so a test can check it exercised them.
"""
from __future__ import annotations

from collections import Counter
from typing import Iterable

import lap
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.distance import cdist

from fairmot_kalman import KalmanFilter

CHI2INV95_4 = 9.4877


TRACKED, LOST, REMOVED = 1, 2, 3


class IdCounter:
    """FairMOT's BaseTrack._count: one counter for every track of every tracker sharing it."""

    def __init__(self) -> None:
        self.count = 0

    def next_id(self) -> int:
        self.count += 1
        return self.count


class STrack:
    shared_kalman = KalmanFilter()

    def __init__(self, tlwh: NDArray, score: float, feat: NDArray, cls: int) -> None:
        self._tlwh = np.asarray(tlwh, dtype=np.float64)
        self.kalman_filter: KalmanFilter | None = None
        self.mean: NDArray | None = None
        self.covariance: NDArray | None = None
        self.is_activated = False
        self.score = score
        self.cls = cls
        self.tracklet_len = 0
        self.smooth_feat: NDArray | None = None
        self.curr_feat: NDArray | None = None
        self.alpha = 0.9
        self.update_features(np.array(feat, dtype=np.float64))
        self.state = 0
        self.track_id = 0
        self.frame_id = 0
        self.start_frame = 0

    @property
    def end_frame(self) -> int:
        return self.frame_id

    def update_features(self, feat: NDArray) -> None:
        feat = feat / np.linalg.norm(feat)
        self.curr_feat = feat
        if self.smooth_feat is None:
            self.smooth_feat = feat
        else:
            self.smooth_feat = self.alpha * self.smooth_feat + (1 - self.alpha) * feat
        self.smooth_feat = self.smooth_feat / np.linalg.norm(self.smooth_feat)

    @staticmethod
    def multi_predict(stracks: list["STrack"]) -> None:
        for st in stracks:
            mean_state = st.mean.copy()
            if st.state != TRACKED:
                mean_state[7] = 0
            st.mean, st.covariance = STrack.shared_kalman.predict(mean_state, st.covariance)

    def activate(self, kalman_filter: KalmanFilter, frame_id: int, counter: IdCounter) -> None:
        self.kalman_filter = kalman_filter
        self.track_id = counter.next_id()
        self.mean, self.covariance = kalman_filter.initiate(self.tlwh_to_xyah(self._tlwh))
        self.tracklet_len = 0
        self.state = TRACKED
        if frame_id == 1:
            self.is_activated = True
        self.frame_id = frame_id
        self.start_frame = frame_id

    def re_activate(self, new_track: "STrack", frame_id: int) -> None:
        self.mean, self.covariance = self.kalman_filter.update(
            self.mean, self.covariance, self.tlwh_to_xyah(new_track.tlwh))
        self.update_features(new_track.curr_feat)
        self.tracklet_len = 0
        self.state = TRACKED
        self.is_activated = True
        self.frame_id = frame_id

    def update(self, new_track: "STrack", frame_id: int) -> None:
        self.frame_id = frame_id
        self.tracklet_len += 1
        self.mean, self.covariance = self.kalman_filter.update(
            self.mean, self.covariance, self.tlwh_to_xyah(new_track.tlwh))
        self.state = TRACKED
        self.is_activated = True
        self.score = new_track.score
        self.update_features(new_track.curr_feat)

    def mark_lost(self) -> None:
        self.state = LOST

    def mark_removed(self) -> None:
        self.state = REMOVED

    @property
    def tlwh(self) -> NDArray:
        if self.mean is None:
            return self._tlwh.copy()
        ret = self.mean[:4].copy()
        ret[2] *= ret[3]
        ret[:2] -= ret[2:] / 2
        return ret

    @property
    def tlbr(self) -> NDArray:
        ret = self.tlwh.copy()
        ret[2:] += ret[:2]
        return ret

    @staticmethod
    def tlwh_to_xyah(tlwh: NDArray) -> NDArray:
        ret = np.asarray(tlwh, dtype=np.float64).copy()
        ret[:2] += ret[2:] / 2
        ret[2] /= ret[3]
        return ret

    def to_xyah(self) -> NDArray:
        return self.tlwh_to_xyah(self.tlwh)

    @staticmethod
    def tlbr_to_tlwh(tlbr: NDArray) -> NDArray:
        ret = np.asarray(tlbr, dtype=np.float64).copy()
        ret[2:] -= ret[:2]
        return ret


# ----------------------------------------------------------------------------- matching

def bbox_ious(boxes: NDArray, query_boxes: NDArray) -> NDArray:
    """cython_bbox.bbox_overlaps: (N, 4) x (K, 4) tlbr -> (N, K), sizes counted x2 - x1 + 1;
    0 where the +1 intersection width or height is not positive."""
    b, q = boxes[:, None, :], query_boxes[None, :, :]
    iw = np.minimum(b[..., 2], q[..., 2]) - np.maximum(b[..., 0], q[..., 0]) + 1
    ih = np.minimum(b[..., 3], q[..., 3]) - np.maximum(b[..., 1], q[..., 1]) + 1
    area_b = (b[..., 2] - b[..., 0] + 1) * (b[..., 3] - b[..., 1] + 1)
    area_q = (q[..., 2] - q[..., 0] + 1) * (q[..., 3] - q[..., 1] + 1)
    inter = iw * ih
    ok = (iw > 0) & (ih > 0)
    return np.where(ok, inter / np.where(ok, area_b + area_q - inter, 1.0), 0.0)


def iou_distance(atracks: list[STrack], btracks: list[STrack]) -> NDArray:
    if not atracks or not btracks:
        return np.zeros((len(atracks), len(btracks)))
    return 1 - bbox_ious(np.array([t.tlbr for t in atracks]), np.array([t.tlbr for t in btracks]))


def embedding_distance(tracks: list[STrack], detections: list[STrack]) -> NDArray:
    cost = np.zeros((len(tracks), len(detections)))
    if cost.size == 0:
        return cost
    det_features = np.asarray([d.curr_feat for d in detections], dtype=np.float64)
    track_features = np.asarray([t.smooth_feat for t in tracks], dtype=np.float64)
    return np.maximum(0.0, cdist(track_features, det_features, "cosine"))


def fuse_motion(kf: KalmanFilter, cost: NDArray, tracks: list[STrack],
                detections: list[STrack], lambda_: float = 0.98) -> NDArray:
    if cost.size == 0:
        return cost
    measurements = np.asarray([d.to_xyah() for d in detections])
    for row, track in enumerate(tracks):
        gd = kf.gating_distance(track.mean, track.covariance, measurements)
        cost[row, gd > CHI2INV95_4] = np.inf
        cost[row] = lambda_ * cost[row] + (1 - lambda_) * gd
    return cost


def linear_assignment(cost: NDArray, thresh: float
                      ) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    if cost.size == 0:
        return [], list(range(cost.shape[0])), list(range(cost.shape[1]))
    _, x, y = lap.lapjv(cost, extend_cost=True, cost_limit=thresh)
    matches = [(i, int(m)) for i, m in enumerate(x) if m >= 0]
    return matches, list(np.where(x < 0)[0]), list(np.where(y < 0)[0])


def joint_stracks(a: list[STrack], b: list[STrack]) -> list[STrack]:
    exists, res = set(), []
    for t in list(a) + list(b):
        if t.track_id not in exists:
            exists.add(t.track_id)
            res.append(t)
    return res


def sub_stracks(a: list[STrack], b: list[STrack]) -> list[STrack]:
    stracks = {t.track_id: t for t in a}
    for t in b:
        stracks.pop(t.track_id, None)
    return list(stracks.values())


def remove_duplicate_stracks(a: list[STrack], b: list[STrack], counts: Counter
                             ) -> tuple[list[STrack], list[STrack]]:
    pdist = iou_distance(a, b)
    dupa, dupb = set(), set()
    for p, q in zip(*np.where(pdist < 0.15)):
        timep = a[p].frame_id - a[p].start_frame
        timeq = b[q].frame_id - b[q].start_frame
        if timep > timeq:
            dupb.add(q)
        else:
            dupa.add(p)
    counts["duplicate_tracked_dropped"] += len(dupa)
    counts["duplicate_lost_dropped"] += len(dupb)
    return ([t for i, t in enumerate(a) if i not in dupa],
            [t for i, t in enumerate(b) if i not in dupb])


# ----------------------------------------------------------------------------- the tracker

class JDETracker:
    """FairMOT's ``JDETracker.update`` on given detections (no network)."""

    def __init__(self, counter: IdCounter, frame_rate: float = 30.0, track_buffer: int = 30,
                 conf_thres: float = 0.4) -> None:
        self.counter = counter
        self.tracked_stracks: list[STrack] = []
        self.lost_stracks: list[STrack] = []
        self.removed_stracks: list[STrack] = []
        self.frame_id = 0
        self.conf_thres = conf_thres
        self.det_thresh = conf_thres
        self.max_time_lost = int(frame_rate / 30.0 * track_buffer)
        self.kalman_filter = KalmanFilter()
        self.counts: Counter = Counter()

    def update(self, dets_tlbr: NDArray, scores: NDArray, feats: NDArray, cls: int
               ) -> list[STrack]:
        self.frame_id += 1
        activated, refind, lost, removed = [], [], [], []
        keep = scores > self.conf_thres
        detections = [STrack(STrack.tlbr_to_tlwh(b), float(s), f, cls)
                      for b, s, f in zip(dets_tlbr[keep], scores[keep], feats[keep])]

        unconfirmed = [t for t in self.tracked_stracks if not t.is_activated]
        tracked = [t for t in self.tracked_stracks if t.is_activated]

        # step 2: embedding + motion
        pool = joint_stracks(tracked, self.lost_stracks)
        STrack.multi_predict(pool)
        dists = fuse_motion(self.kalman_filter, embedding_distance(pool, detections), pool,
                            detections)
        matches, u_track, u_detection = linear_assignment(dists, thresh=0.4)
        for it, idet in matches:
            track, det = pool[it], detections[idet]
            if track.state == TRACKED:
                track.update(det, self.frame_id)
                activated.append(track)
            else:
                if track.state == REMOVED:     # expired last frame, still in the Lost list
                    self.counts["refound_after_expiry"] += 1
                track.re_activate(det, self.frame_id)
                refind.append(track)
                self.counts["reactivated"] += 1

        # step 3: IoU, Tracked tracks only
        detections = [detections[i] for i in u_detection]
        r_tracked = [pool[i] for i in u_track if pool[i].state == TRACKED]
        matches, u_track, u_detection = linear_assignment(iou_distance(r_tracked, detections), 0.5)
        for it, idet in matches:
            r_tracked[it].update(detections[idet], self.frame_id)
            activated.append(r_tracked[it])
            self.counts["iou_matched"] += 1
        for it in u_track:
            track = r_tracked[it]
            if track.state != LOST:
                track.mark_lost()
                lost.append(track)

        # unconfirmed
        detections = [detections[i] for i in u_detection]
        matches, u_unconfirmed, u_detection = linear_assignment(
            iou_distance(unconfirmed, detections), 0.7)
        for it, idet in matches:
            unconfirmed[it].update(detections[idet], self.frame_id)
            activated.append(unconfirmed[it])
        for it in u_unconfirmed:
            unconfirmed[it].mark_removed()
            removed.append(unconfirmed[it])
            self.counts["unconfirmed_removed"] += 1

        # step 4: new tracks
        for inew in u_detection:
            track = detections[inew]
            if track.score < self.det_thresh:
                continue
            track.activate(self.kalman_filter, self.frame_id, self.counter)
            activated.append(track)

        # step 5: expire Lost tracks, list bookkeeping, duplicates
        for track in self.lost_stracks:
            if self.frame_id - track.end_frame > self.max_time_lost:
                track.mark_removed()
                removed.append(track)
                self.counts["expired"] += 1
        self.tracked_stracks = [t for t in self.tracked_stracks if t.state == TRACKED]
        self.tracked_stracks = joint_stracks(self.tracked_stracks, activated)
        self.tracked_stracks = joint_stracks(self.tracked_stracks, refind)
        self.lost_stracks = sub_stracks(self.lost_stracks, self.tracked_stracks)
        self.lost_stracks.extend(lost)
        gone = {t.track_id for t in self.removed_stracks}
        self.counts["lost_again_dropped"] += sum(t.track_id in gone for t in lost)
        self.lost_stracks = sub_stracks(self.lost_stracks, self.removed_stracks)
        self.removed_stracks.extend(removed)
        self.tracked_stracks, self.lost_stracks = remove_duplicate_stracks(
            self.tracked_stracks, self.lost_stracks, self.counts)
        return [t for t in self.tracked_stracks if t.is_activated]


def run_reference(frames: Iterable[tuple[NDArray, NDArray, NDArray, NDArray]],
                  per_class: bool, frame_rate: float = 30.0
                  ) -> tuple[list[dict[int, NDArray]], Counter]:
    """Frames of (boxes_xyxy (N, 4), scores (N,), classes (N,), embeddings (N, D)) ->
    per frame {track id: Kalman tlbr (4,)}, and the summed event counts.

    per_class: one JDETracker per class (created when the class first appears, updated every
    frame in class order, all sharing one ID counter); else one tracker for everything.
    """
    counter = IdCounter()
    trackers: dict[int, JDETracker] = {}
    out: list[dict[int, NDArray]] = []
    for boxes, scores, classes, embs in frames:
        keys = sorted(set(trackers) | set(np.unique(classes).tolist())) if per_class else [0]
        frame_out: dict[int, NDArray] = {}
        for c in keys:
            trk = trackers.setdefault(c, JDETracker(counter, frame_rate))
            while trk.frame_id < len(out):       # a class seen late: catch its clock up
                trk.update(np.zeros((0, 4)), np.zeros(0), np.zeros((0, embs.shape[1])), c)
            sel = classes == c if per_class else np.ones(len(classes), bool)
            for t in trk.update(boxes[sel].astype(np.float64), scores[sel].astype(np.float64),
                                embs[sel], c):
                frame_out[t.track_id] = t.tlbr
        out.append(frame_out)
    counts: Counter = Counter()
    for trk in trackers.values():
        counts.update(trk.counts)
    return out, counts
