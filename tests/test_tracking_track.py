"""Track state: embedding EMA, MTC candidacy rules, and the MTC decision on hand cases."""
from __future__ import annotations

import numpy as np

from amot_cli.tracking import kalman
from amot_cli.tracking.mtc import CONTINUE, LOST, REMOVE, mtc_decide
from amot_cli.tracking.track import Track, TrackState


def _track(frame=1):
    mean, cov = kalman.initiate(np.array([[50.0, 50.0, 1.0, 20.0]]))
    return Track(7, 4, mean[0], cov[0], 0.9, np.array([1.0, 0.0], np.float32),
                 np.array([50.0, 50.0]), frame, True, 20)


def test_embedding_ema_then_l2_normalise():
    t = _track()
    t.update_embedding(np.array([0.0, 1.0], np.float32), 0.9)
    # 0.9 [1, 0] + 0.1 [0, 1] = [0.9, 0.1], norm 0.905539
    np.testing.assert_allclose(t.smooth_emb, [0.993884, 0.110432], atol=1e-6)
    np.testing.assert_allclose(t.curr_emb, [0, 1])
    assert t.query_emb is t.curr_emb
    t.mark_lost()
    assert t.state == TrackState.Lost and t.query_emb is t.smooth_emb


def test_mtc_candidacy_needs_history_recent_and_consecutive():
    t = _track(frame=1)
    for f in range(2, 10):         # frames 1..9: 9 entries
        t.history.append(f)
    assert not t.is_mtc_candidate(10, 10, 3)      # only 9 entries
    t.history.append(10)                          # 10 entries, last = 10
    assert t.is_mtc_candidate(11, 10, 3)
    assert not t.is_mtc_candidate(12, 10, 3)      # not updated on the previous frame
    t.history.extend([12, 13])                    # ..., 10, 12, 13: last 3 not consecutive
    assert not t.is_mtc_candidate(14, 10, 3)
    t.history.append(14)                          # 12, 13, 14
    assert t.is_mtc_candidate(15, 10, 3)
    assert len(t.history) <= 20


def test_mtc_decide_hand_cases():
    kf = np.array([[0, 0, 10, 10],          # centre (5, 5)
                   [100, 100, 110, 110],    # centre (105, 105)
                   [200, 0, 210, 10],       # centre (205, 5)
                   [-20, 0, -10, 10]],      # centre (-15, 5): outside the image
                  float)
    reid = np.array([[8, 5], [105, 109], [205, 5], [-15, 5]], float)  # d = 3, 4, 0, 0
    dets = np.array([[202, 0, 212, 10]], float)   # IoU with track 2 = 80/120 = .667
    out = mtc_decide(kf, reid, dets, 3.0, 0.2, image_hw=(300, 400))
    assert list(out) == [CONTINUE, LOST, LOST, REMOVE]
    # without image size nothing is removed; an overlap just below 0.2 does not veto
    far = np.array([[208, 0, 218, 10]], float)    # IoU = 20/180 = .111
    assert list(mtc_decide(kf, reid, far, 3.0, 0.2)) == [CONTINUE, LOST, CONTINUE, CONTINUE]
    assert mtc_decide(np.zeros((0, 4)), np.zeros((0, 2)), dets, 3.0, 0.2).shape == (0,)
