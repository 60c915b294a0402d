"""H264Writer: playable H.264 files under a hidden name until closed, nothing left on a stop,
ffmpeg's own reason on failure, and an encoder started without Python code in the forked child."""
from __future__ import annotations

import gc
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from amot_cli.errors import AmotError
from amot_cli.io.video_writer import H264Writer

REPO = Path(__file__).resolve().parents[1]


def _probe(path: Path) -> tuple[int, str]:
    """(frame count, ffmpeg's description of the video stream) of ``path``."""
    import imageio_ffmpeg

    frames = imageio_ffmpeg.count_frames_and_secs(str(path))[0]
    info = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                          capture_output=True, text=True).stderr
    (stream,) = [ln for ln in info.splitlines() if "Video:" in ln]
    return frames, stream


def test_odd_sized_frames_make_a_playable_h264_file_renamed_on_close(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    writer = H264Writer(tmp_path / "clip.mp4", 29.97)
    for _ in range(12):
        writer.write(rng.integers(0, 255, (97, 131, 3), dtype=np.uint8))
        assert [p.name for p in tmp_path.iterdir()] in ([], [".clip.partial.mp4"])
    writer.close()
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]
    frames, stream = _probe(tmp_path / "clip.mp4")
    assert frames == 12
    assert "h264" in stream and "yuv420p" in stream and "132x98" in stream and "29.97 fps" in stream


def test_stopped_writers_leave_nothing_behind(tmp_path: Path, capfd) -> None:
    """A stop between starting the encoder and its first frame (e.g. Ctrl-C), or after some
    frames, leaves no file and nothing on stderr, with abort() or only the garbage collector."""
    writer = H264Writer(tmp_path / "clip.mp4", 25.0)
    writer.open(64, 48)
    writer.abort()
    writer.abort()   # twice is harmless
    writer = H264Writer(tmp_path / "clip2.mp4", 25.0)
    writer.open(64, 48)
    del writer
    gc.collect()
    writer, partial = H264Writer(tmp_path / "clip3.mp4", 25.0), tmp_path / ".clip3.partial.mp4"
    deadline = time.monotonic() + 20
    while not partial.exists() and time.monotonic() < deadline:   # ffmpeg creates it when it likes
        writer.write(np.zeros((48, 64, 3), np.uint8))
        time.sleep(0.01)
    assert partial.exists()
    del writer
    gc.collect()
    assert list(tmp_path.iterdir()) == []
    assert capfd.readouterr().err == ""


def test_a_writer_without_frames_keeps_no_file(tmp_path: Path) -> None:
    writer = H264Writer(tmp_path / "empty.mp4", 25.0)
    writer.open(64, 48)
    with pytest.raises(AmotError, match="empty.mp4: no frame was written"):
        writer.close()
    assert list(tmp_path.iterdir()) == []


def test_ffmpeg_failure_is_one_line_with_its_first_error(tmp_path: Path) -> None:
    writer = H264Writer(tmp_path / "bad.mp4", 25.0, preset="nonsense")
    with pytest.raises(AmotError) as info:
        for _ in range(200):   # the pipe takes a few frames before ffmpeg has failed
            writer.write(np.zeros((240, 320, 3), np.uint8))
        writer.close()
    message = str(info.value)
    assert message.startswith("bad.mp4: ffmpeg") and "invalid preset 'nonsense'" in message
    assert "\n" not in message
    writer.abort()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(AmotError, match="frame size changed"):
        ok = H264Writer(tmp_path / "ok.mp4", 25.0)
        ok.write(np.zeros((48, 64, 3), np.uint8))
        ok.write(np.zeros((48, 66, 3), np.uint8))
    ok.abort()


def test_encoder_starts_without_python_in_the_child(tmp_path: Path, monkeypatch) -> None:
    """``preexec_fn`` (imageio-ffmpeg's ``write_frames`` passes ``os.setpgrp``) runs Python in
    the forked child, which can deadlock while other threads hold locks: the tracker then hangs
    on its first frame. The encoder must get its own process group from ``start_new_session``."""
    calls: list[dict] = []
    real = subprocess.Popen

    def spy(*args, **kw):
        calls.append(kw)
        return real(*args, **kw)

    monkeypatch.setattr(subprocess, "Popen", spy)
    writer = H264Writer(tmp_path / "clip.mp4", 25.0)
    writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.close()
    assert len(calls) == 1 and calls[0].get("preexec_fn") is None and calls[0].get("start_new_session") is True


def test_ctrl_c_to_the_terminal_process_group_does_not_cut_the_video(tmp_path: Path) -> None:
    """A terminal's Ctrl-C signals the whole foreground process group. The encoder is outside
    it, so the stop path of ``amot track`` can still finish the file: frames written after the
    SIGINT are in it."""
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        import numpy as np
        sys.path.insert(0, {str(REPO)!r})
        from amot_cli.io.video_writer import H264Writer
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # this process stands in for amot's handler
        w = H264Writer({str(tmp_path / 'clip.mp4')!r}, 25.0)
        for i in range(5):
            w.write(np.full((48, 64, 3), i, np.uint8))
        os.killpg(0, signal.SIGINT)
        time.sleep(0.5)
        for i in range(5):
            w.write(np.full((48, 64, 3), 100 + i, np.uint8))
        w.close()
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                          start_new_session=True)   # its own group: the SIGINT reaches no one else
    assert proc.returncode == 0, proc.stderr
    assert _probe(tmp_path / "clip.mp4")[0] == 10


def test_a_stalled_encoder_cannot_hang_the_stop_path(tmp_path: Path, monkeypatch) -> None:
    """An encoder that stops reading its pipe (a hung child) blocks the drawing thread's write;
    finishing the video then gives up after the stall limit, kills it, keeps no file and says why."""
    from amot_cli import pipeline
    from amot_cli.tracking.tracker import TrackedObjects

    monkeypatch.setattr(pipeline, "ENCODER_STALL_S", 1.0)
    monkeypatch.setattr(H264Writer, "command", lambda self, w, h: ["sleep", "600"])   # never reads stdin
    writer = pipeline._Writer(tmp_path / "clip.mp4", 25.0, pipeline.TrackOptions())
    writer.start()
    writer.start_encoder(320, 240)
    proc = writer.video._proc
    none = TrackedObjects(np.zeros(0, np.int64), np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                          np.zeros(0, np.int32), np.zeros(0, bool))
    for number in range(1, 9):   # more than the pipe and the queue hold
        try:
            writer.inbox.put((np.zeros((240, 320, 3), np.uint8), none, number), timeout=0.5)
        except Exception:  # noqa: BLE001 - the queue is full: the thread is stuck, as intended
            break
    t0 = time.monotonic()
    with pytest.raises(AmotError, match="video encoding failed: the encoder took no frame for 1 s"):
        writer.finish(keep=True)
    assert time.monotonic() - t0 < 15
    assert not writer.is_alive() and proc.poll() is not None
    assert list(tmp_path.iterdir()) == []


def test_close_gives_up_on_an_encoder_that_stops_writing_without_exiting(tmp_path: Path, monkeypatch) -> None:
    from amot_cli.io import video_writer

    monkeypatch.setattr(video_writer, "CLOSE_STALL_S", 1.0)
    monkeypatch.setattr(H264Writer, "command", lambda self, w, h: ["sh", "-c", "cat > /dev/null; exec sleep 600"])
    writer = H264Writer(tmp_path / "clip.mp4", 25.0)
    writer.write(np.zeros((48, 64, 3), np.uint8))
    proc = writer._proc
    t0 = time.monotonic()
    with pytest.raises(AmotError, match="clip.mp4: ffmpeg stopped writing for 1 s without finishing"):
        writer.close()
    assert time.monotonic() - t0 < 10
    assert proc.poll() is not None and list(tmp_path.iterdir()) == []
