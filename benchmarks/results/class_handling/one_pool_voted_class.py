"""Record of a trial (2026-12-24, not adopted): association in one pool (``per_class=False``,
FairMOT's class-agnostic tracker) with the track's class voted: the class whose matched
detections' scores sum highest, updated on every match, instead of the class that started it.
Rows: AMOT and the baseline preset per class (as bundled) and in one pool with the vote, on the
fixed benchmark split (the same detections for every row).

    python benchmarks/results/class_handling/one_pool_voted_class.py --out runs/one_pool_vote
"""
from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from amot_cli.tracking import tracker as tracker_module  # noqa: E402
from amot_cli.tracking.config import TrackerConfig  # noqa: E402
from benchmarks import common  # noqa: E402
from benchmarks.common import TrackerSpec  # noqa: E402

P = TrackerConfig.preset
Tracker = tracker_module.Tracker
_apply, _start = Tracker._apply_matches, Tracker._start_tracks


def votes(tracker) -> dict[int, dict[int, float]]:
    """track id -> class -> summed detection scores, kept on the tracker (one per sequence and row)."""
    if not hasattr(tracker, "class_votes"):
        tracker.class_votes = defaultdict(lambda: defaultdict(float))
    return tracker.class_votes


def apply_matches(self, f, pairs):
    _apply(self, f, pairs)
    if self.config.per_class:
        return
    for t, d in zip(pairs[:, 0], pairs[:, 1]):
        track = f.tracks[t]
        mine = votes(self)[track.track_id]
        mine[int(f.dets.classes[d])] += float(f.dets.scores[d])
        track.cls = max(mine, key=mine.get)


def start_tracks(self, dets, idx):
    first = len(self.tracks)
    _start(self, dets, idx)
    if not self.config.per_class:
        for track, d in zip(self.tracks[first:], idx):
            votes(self)[track.track_id][int(dets.classes[d])] += float(dets.scores[d])


Tracker._apply_matches, Tracker._start_tracks = apply_matches, start_tracks


def specs(args):
    return [TrackerSpec("amot", P("amot"), label="AMOT"),
            TrackerSpec("amot_vote", P("amot", per_class=False), label="AMOT, one pool, voted class"),
            TrackerSpec("baseline", P("baseline"), label="baseline"),
            TrackerSpec("baseline_vote", P("baseline", per_class=False), label="baseline, one pool, voted class")]


def finish(args, seqs, runs, det, detector):
    tables = common.split_tables("Per class or one pool with a voted class",
                                 [("AMOT, per class", "amot"), ("AMOT, one pool, voted", "amot_vote"),
                                  ("baseline, per class", "baseline"), ("baseline, one pool, voted", "baseline_vote")])
    return common.finish_benchmark("one_pool_voted_class", "Per class or one pool with a voted class", args, seqs,
                                   specs(args), runs, det, detector, tables, [])


common.standalone_main(__doc__, specs, finish, sys.argv[1:])
