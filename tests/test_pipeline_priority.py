"""The decode/encode side of the frame loop runs at lowered CPU priority (Linux), the main
thread and the network at normal priority."""
from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest

from amot_cli import pipeline

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")


def _nice_of_thread(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


def test_yield_to_network_lowers_only_the_calling_thread() -> None:
    main_before = _nice_of_thread(threading.get_native_id())
    seen: dict[str, int] = {}

    def worker() -> None:
        tid = threading.get_native_id()
        before = _nice_of_thread(tid)
        pipeline.yield_to_network(3)
        seen["delta"] = _nice_of_thread(tid) - before
        inner: dict[str, int] = {}
        child = threading.Thread(target=lambda: inner.setdefault("nice", _nice_of_thread(threading.get_native_id())))
        child.start()
        child.join()
        seen["child"] = inner["nice"] - before

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"delta": 3, "child": 3}            # lowered, and inherited by its threads
    assert _nice_of_thread(threading.get_native_id()) == main_before


def test_the_encoder_process_inherits_the_lowered_priority(tmp_path: Path) -> None:
    writer = pipeline._Writer(tmp_path / "clip.mp4", 25.0, pipeline.TrackOptions())
    writer.start_encoder(64, 48)
    try:
        # the encoder's own pid: /proc/<pid>/task/*/children is not reliable while the exiting
        # spawn thread's children are being handed to another thread (proc(5))
        stat = Path(f"/proc/{writer.video._proc.pid}/stat").read_text()
        nice = int(stat[stat.rindex(")") + 2:].split()[16])     # field 19 of proc(5): nice
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        assert nice == min(19, mine + pipeline.BACKGROUND_NICENESS)
    finally:
        writer.video.abort()

