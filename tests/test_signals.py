"""SIGTERM and SIGHUP stop ``amot track`` as Ctrl-C does: real signals sent to a real process."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import communicate_or_dump, make_contract_model
from amot_cli.synth.writer import write_sequences

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``a-short.mp4`` (8 frames) and ``b-long.mp4`` (160 frames): the signal comes during b,
    long enough that b is still being tracked when the signal arrives (with 48 frames the
    test failed once; the cause was not captured, a finished b is the likely one)."""
    root = tmp_path_factory.mktemp("sig")
    short = write_sequences(root / "s", 1, 8, seed=2, preset="easy", size=(256, 160), video=True)[0]
    long = write_sequences(root / "l", 1, 160, seed=3, preset="easy", size=(256, 160), video=True)[0]
    (root / "batch").mkdir()
    shutil.copy(root / "s" / f"{short.name}.mp4", root / "batch" / "a-short.mp4")
    shutil.copy(root / "l" / f"{long.name}.mp4", root / "batch" / "b-long.mp4")
    return root


def amot_cmd(*args: object) -> list[str]:
    return [sys.executable, "-c", "from amot_cli.cli import main; main()", *map(str, args)]


def amot_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
            "PYTHONFAULTHANDLER": "1"}


def wait_for(predicate, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"amot ended early ({proc.returncode}): {proc.stderr.read()}")
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.02)


@pytest.mark.parametrize("signum,workers", [(signal.SIGTERM, 1), (signal.SIGHUP, 2)])
def test_signal_mid_batch_is_clean_then_resume(batch: Path, tmp_path: Path, signum: int, workers: int) -> None:
    model = make_contract_model(tmp_path / "toy.onnx", input_hw=(96, 160))
    out = tmp_path / "out"
    args = ["track", batch / "batch", "--model", model, "-o", out, "--quiet", "--threads", "1"]
    if workers > 1:
        args += ["--workers", workers]
    proc = subprocess.Popen(amot_cmd(*args), env=amot_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        # b-long is being encoded (its hidden partial video exists); with one worker a-short is done
        first_done = (lambda: (out / "a-short.txt").is_file()) if workers == 1 else (lambda: True)
        wait_for(lambda: first_done() and (out / ".b-long.partial.mp4").is_file(), 120, proc)
        proc.send_signal(signum)
        _, err = communicate_or_dump(proc, 60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err
    lines = err.strip().splitlines()
    assert lines and all(line.startswith("amot: ") for line in lines), err  # no ffmpeg noise, no traceback
    assert f"interrupted ({signal.Signals(signum).name})" in lines[-1] and "--resume" in lines[-1]
    assert not (out / "b-long.txt").exists() and not list(out.glob(".*"))  # no partial files
    summary = json.loads((out / "summary.json").read_text())
    assert {"source": str(batch / "batch" / "b-long.mp4"), "status": "interrupted",
            "error": "interrupted"} in summary["failures"]
    if workers == 1:
        assert [s["name"] for s in summary["sequences"]] == ["a-short"]
        assert summary["sequences"][0]["status"] == "ok" and (out / "a-short.mp4").is_file()
    done = subprocess.run(amot_cmd(*args, "--resume"), env=amot_env(), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    names = {s["name"]: s["status"] for s in json.loads((out / "summary.json").read_text())["sequences"]}
    assert names == {"a-short": "ok", "b-long": "ok"}
    assert (out / "b-long.txt").is_file() and (out / "b-long.mp4").is_file()


def test_a_signal_raises_at_once_outside_polled_and_between_frames_inside() -> None:
    """Outside :func:`polled` the first SIGTERM raises where the main thread is; inside, it is
    recorded and raised by ``raise_if_stopped`` (never inside a queue's lock); a second signal
    is recorded and ignored; the previous handler comes back afterwards."""
    from amot_cli import signals

    before = signal.getsignal(signal.SIGTERM)
    with signals.stop_on_signals():
        with pytest.raises(signals.Stopped) as info:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)   # the handler raises before this returns
        assert info.value.signum == signal.SIGTERM and signals.exit_code() == 143
    assert signal.getsignal(signal.SIGTERM) is before
    with signals.stop_on_signals():
        with pytest.raises(signals.Stopped):
            with signals.polled():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)   # handled, only recorded
                assert signals.received() == signal.SIGTERM
                os.kill(os.getpid(), signal.SIGINT)   # a second one: recorded, ignored
                time.sleep(0.05)
                with pytest.raises(signals.Stopped) as info:
                    signals.raise_if_stopped()
                assert info.value.signum == signal.SIGTERM
        with pytest.raises(signals.Stopped):   # a block entered after a signal raises at once
            with signals.polled():
                raise AssertionError("not reached")
    with signals.stop_on_signals():
        entered_after = []
        with pytest.raises(signals.Stopped):   # one left unraised inside raises at the block's end
            with signals.polled():
                os.kill(os.getpid(), signal.SIGHUP)
                time.sleep(0.05)
            entered_after.append(True)
        assert entered_after == [] and signals.exit_code() == 129
    assert signal.getsignal(signal.SIGTERM) is before


def test_stops_between_queue_hand_offs_never_leak_a_queue_lock() -> None:
    """1500 SIGHUPs at about 1 ms against the pipeline's queue helpers inside ``polled``: every
    stop raises from ``raise_if_stopped``, no queue lock stays held, no "release unlocked lock".
    (``python tests/signal_harness.py --raw 20000`` shows the hazard without ``polled``: there a
    few stops in a thousand land inside ``Condition.__enter__``/``__exit__`` and leak the lock.)"""
    proc = subprocess.run([sys.executable, str(REPO / "tests" / "signal_harness.py"), "1500"],
                          capture_output=True, text=True, timeout=120, env=amot_env())
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["stops"] >= 300, result   # the signals did arrive inside the loop (1100+ under load)
    assert result["leaks"] == 0 and result["runtime_errors"] == 0, result
    assert set(result["raised_in"]) == {"raise_if_stopped"}, result
