"""Stop signals against queue hand-offs: can a stop leave a ``queue.Queue``'s lock held?

    python tests/signal_harness.py [--raw] [SIGNALS]

The main thread hands items through two queues to an echo thread, as ``track_sequence`` does
with its worker threads, inside ``stop_on_signals``; a second process sends SIGHUP about every
millisecond. Each stop ends one ``stop_on_signals`` block; after it, a queue whose mutex stays
held with nobody inside is a leak (it would block the clean stop's next put for ever). By
default the loop runs inside ``signals.polled`` with the pipeline's own queue helpers; ``--raw``
drops ``polled``, so the handler raises wherever the main thread is (amot before 2026-12-24).
Prints one JSON line: stops, leaks, and where the raw handler interrupted the main thread.
"""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from contextlib import nullcontext
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from amot_cli import signals  # noqa: E402
from amot_cli.pipeline import _get_polling, _put_until  # noqa: E402


def main(argv: list[str]) -> None:
    raw = "--raw" in argv
    count = int(next((a for a in argv if a.isdigit()), "3000"))
    signal.signal(signal.SIGHUP, signal.SIG_IGN)   # between two blocks a signal is dropped
    ahead: queue.Queue = queue.Queue(maxsize=2)
    back: queue.Queue = queue.Queue(maxsize=2)

    def echo() -> None:
        while True:
            try:
                back.put(ahead.get(timeout=0.05), timeout=0.05)
            except (queue.Empty, queue.Full):
                pass

    threading.Thread(target=echo, daemon=True).start()
    sender = subprocess.Popen([sys.executable, "-c", "import os, signal, sys, time\n"
                               f"for _ in range({count}):\n"
                               f"    os.kill({os.getpid()}, signal.SIGHUP)\n    time.sleep(0.001)"])
    stops = leaks = errors = 0
    where: dict[str, int] = {}
    while sender.poll() is None:
        try:
            with signals.stop_on_signals(), (nullcontext() if raw else signals.polled()):
                while sender.poll() is None:   # the last block ends with the sender
                    signals.raise_if_stopped()   # the frame loop's check
                    _put_until(ahead, 1, signals.raise_if_stopped)
                    _get_polling(back)
        except signals.Stopped as exc:
            stops += 1
            tb, names = exc.__traceback__, []
            while tb is not None:
                names.append(tb.tb_frame.f_code.co_name)
                tb = tb.tb_next
            key = names[-2] if names[-1] == "_handler" else names[-1]
            where[key] = where.get(key, 0) + 1
        except RuntimeError:   # "release unlocked lock": a lock released by the wrong party
            errors += 1
        for q in (ahead, back):
            if q.mutex.locked():
                time.sleep(0.05)   # the echo thread holds it for microseconds only
                if q.mutex.locked():
                    leaks += 1
                    q.mutex.release()   # repaired, to go on counting
    print(json.dumps({"stops": stops, "leaks": leaks, "runtime_errors": errors,
                      "raised_in": dict(sorted(where.items(), key=lambda kv: -kv[1]))}))


if __name__ == "__main__":
    main(sys.argv[1:])
