"""Live sources served on 127.0.0.1 by the bundled ffmpeg: bounded latency with counted drops,
JSON lines, rows flushed per frame, a stream that stops mid-way, reconnection, stop by signal."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import communicate_or_dump, make_contract_model, run_amot
from amot_cli.io.mot_text import read_mot
from amot_cli.io.streams import is_live_input, open_stream, stream_name

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_contract_model(tmp_path_factory.mktemp("m") / "toy.onnx", input_hw=(96, 160))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ffmpeg() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def serve(url: str, seconds: float, fps: int, listen: bool) -> subprocess.Popen:
    """ffmpeg sending a test pattern in real time (``-re``) as MPEG-TS to ``url`` on loopback."""
    cmd = [ffmpeg(), "-hide_banner", "-loglevel", "error", "-re", "-f", "lavfi", "-i",
           f"testsrc2=size=320x192:rate={fps}", "-t", str(seconds), "-c:v", "libx264", "-preset", "ultrafast",
           "-g", "10", "-f", "mpegts"] + (["-listen", "1"] if listen else []) + [url]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def amot(*args: object, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "PYTHONFAULTHANDLER": "1"}
    return subprocess.Popen([sys.executable, "-c", "from amot_cli.cli import main; main()", *map(str, args)],
                            env=env, text=True, **kw)


def video_frames(path: Path) -> int:
    import imageio_ffmpeg

    return imageio_ffmpeg.count_frames_and_secs(str(path))[0]


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_live_http_stream_bounded_latency_drops_and_jsonl(model: Path, tmp_path: Path) -> None:
    """A 100 fps stream is faster than the tracker: old frames are dropped and counted, every
    JSON line arrives within a bounded time of its frame's capture, all of it on stdout."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    server = serve(url, 3, 100, listen=True)
    time.sleep(0.5)
    out = tmp_path / "out"
    proc = amot("track", url, "--model", model, "-o", out, "--threads", "1", "--quiet", "--jsonl", "-",
                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        lines = []
        for line in proc.stdout:
            lines.append((time.time(), json.loads(line)))
        rc = proc.wait(timeout=60)
    finally:
        stop(proc, server)
    assert rc == 0, proc.stderr.read()
    name = stream_name(url)
    (entry,) = json.loads((out / "summary.json").read_text())["sequences"]
    stats = entry["source_stats"]
    assert entry["status"] == "ok" and entry["kind"] == "stream" and entry["source"] == url
    assert stats["received"] >= 250  # 300 sent; the first frames before the first key frame are lost
    assert entry["frames"] == len(lines) and stats["received"] == entry["frames"] + stats["dropped"]
    assert stats["dropped"] > 0
    latencies = [arrived - obj["time"] for arrived, obj in lines]
    assert max(latencies) < 2.0, max(latencies)  # without dropping it would grow to seconds
    frames = [obj["frame"] for _, obj in lines]
    assert frames == sorted(frames) and frames[-1] <= stats["received"]
    first = lines[0][1]
    assert first["sequence"] == name and set(first) >= {"frame", "time", "tracks", "latency_ms", "dropped"}
    track = first["tracks"][0]
    assert set(track) == {"id", "class", "class_name", "box", "score"} and len(track["box"]) == 4
    rows = read_mot(out / f"{name}.txt")
    assert set(rows.frames.tolist()) == {obj["frame"] for _, obj in lines if obj["tracks"]}
    assert video_frames(out / f"{name}.mp4") == entry["frames"]


def test_stream_stopped_midway_reconnects_and_keeps_playable_video(model: Path, tmp_path: Path) -> None:
    """The sender is killed mid-stream; with --reconnect a new sender on the same port is picked up
    (frame numbers go on); when it ends the retries run out and the outputs are complete."""
    port = free_port()
    url = f"tcp://127.0.0.1:{port}"
    first = serve(f"{url}?listen=1", 30, 25, listen=False)
    time.sleep(0.5)
    out = tmp_path / "out"
    proc = amot("track", url, "--model", model, "-o", out, "--threads", "1", "--quiet", "--reconnect", "3",
                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    name = stream_name(url)
    try:
        txt = out / f"{name}.txt"
        end = time.monotonic() + 30
        while not (txt.is_file() and len(txt.read_text().splitlines()) > 0) and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.6)
        rows_mid = read_mot(txt)  # rows are flushed frame by frame while the stream runs
        first.kill()  # the stream stops in the middle
        first.wait()
        time.sleep(0.3)
        second = serve(f"{url}?listen=1", 1.5, 25, listen=False)
        rc = proc.wait(timeout=60)
    finally:
        stop(proc, first)
    second.wait(timeout=30)
    assert rc == 0, proc.stderr.read()
    assert len(rows_mid) > 0
    (entry,) = json.loads((out / "summary.json").read_text())["sequences"]
    assert entry["status"] == "ok" and entry["source_stats"]["reconnects"] == 1
    rows = read_mot(out / f"{name}.txt")
    assert rows.frames.max() > rows_mid.frames.max()
    assert (rows.frames[: len(rows_mid)] == rows_mid.frames).all()  # the final file extends the live one
    assert video_frames(out / f"{name}.mp4") == entry["frames"]
    assert not list(out.glob(".*"))


def test_udp_stream_stopped_by_sigterm_keeps_outputs(model: Path, tmp_path: Path) -> None:
    port = free_port()
    url = f"udp://127.0.0.1:{port}"
    out = tmp_path / "out"
    proc = amot("track", url, "--model", model, "-o", out, "--threads", "1", "--quiet",
                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(1.0)  # the receiver listens before the sender starts
    sender = serve(url, 20, 25, listen=False)
    name = stream_name(url)
    try:
        txt = out / f"{name}.txt"
        end = time.monotonic() + 30
        while not (txt.is_file() and len(txt.read_text().splitlines()) > 20) and time.monotonic() < end:
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = communicate_or_dump(proc, 60)
    finally:
        stop(proc, sender)
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == [f"amot: error: interrupted (SIGTERM): 1 sequence(s) complete in {out}"]
    (entry,) = json.loads((out / "summary.json").read_text())["sequences"]
    assert entry["status"] == "stopped" and entry["frames"] > 0
    assert video_frames(out / f"{name}.mp4") == entry["frames"]  # finished, playable
    assert len(set(read_mot(out / f"{name}.txt").frames.tolist())) <= entry["frames"]
    assert not list(out.glob(".*"))


def test_unreachable_stream_and_camera_fail_in_one_line(model: Path, tmp_path: Path, capsys) -> None:
    url = f"tcp://127.0.0.1:{free_port()}"
    code = run_amot(["track", url, "camera:9", "--model", model, "-o", tmp_path / "o", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 3 and "Traceback" not in "".join(err)
    assert err[0].startswith(f"amot: failed: {url}: ") and "no frame received (cannot open the stream)" in err[0]
    assert err[1].startswith("amot: failed: camera:9: ")
    assert err[2] == "amot: error: all 2 sources failed"


@pytest.mark.parametrize("url, why", [("rtsp://host:abc/x", "Port could not be cast"),
                                       ("rtsp://host:70000/x", "Port out of range"),
                                       ("rtsp://[::1/x", "Invalid IPv6 URL")])
def test_malformed_stream_url_is_one_line(model: Path, tmp_path: Path, capsys, url: str, why: str) -> None:
    assert run_amot(["track", url, "--model", model, "-o", tmp_path / "o", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"amot: error: {url}: bad stream URL") and why in err[0]


def test_unwritable_jsonl_is_one_line(model: Path, tmp_path: Path, capsys) -> None:
    (tmp_path / "a-file").write_text("")
    video = REPO / "samples" / "synth-uav-s1-00.mp4"
    assert run_amot(["track", video, "--model", model, "-o", tmp_path / "o", "--quiet",
                     "--jsonl", tmp_path / "a-file" / "x.jsonl"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("amot: error: cannot write --jsonl ")


def test_stream_inputs_are_recognised() -> None:
    for text in ("rtsp://cam.local:554/live", "http://127.0.0.1:8080/x.ts", "udp://127.0.0.1:5000",
                 "tcp://127.0.0.1:9", "/dev/video0", "camera:2", "SRT://host:1"):
        assert is_live_input(text), text
    for text in ("video.mp4", "clips/", "file:///tmp/x.mp4", "camera:x", "/dev/videos"):
        assert not is_live_input(text), text
    assert stream_name("rtsp://cam.local:554/live/main") == "rtsp-cam.local-554-live-main"
    assert stream_name("camera:2") == "camera2" and stream_name("/dev/video1") == "video1"
    src = open_stream("udp://127.0.0.1:5000")
    assert src.live and src.location == "udp://127.0.0.1:5000" and src.num_frames is None


def test_jsonl_file_for_a_video_matches_the_mot_rows(model: Path, tmp_path: Path) -> None:
    from amot_cli.synth.writer import write_sequences

    seq = write_sequences(tmp_path / "g", 1, 6, seed=5, preset="easy", size=(256, 160), video=True)[0]
    out, jsonl = tmp_path / "out", tmp_path / "frames.jsonl"
    jsonl.write_text("stale line from an earlier run\n")
    assert run_amot(["track", tmp_path / "g" / f"{seq.name}.mp4", "--model", model, "-o", out, "--quiet",
                     "--jsonl", jsonl, "--no-save-video"]) == 0
    objs = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert [o["frame"] for o in objs] == [1, 2, 3, 4, 5, 6] and {o["sequence"] for o in objs} == {seq.name}
    assert all("latency_ms" not in o for o in objs)  # files have no capture time
    rows = read_mot(out / f"{seq.name}.txt")
    for o in objs:
        mine = rows.select(rows.frames == o["frame"])
        assert sorted(t["id"] for t in o["tracks"]) == sorted(mine.ids.tolist())
        for t in o["tracks"]:
            k = mine.ids.tolist().index(t["id"])
            assert t["box"] == pytest.approx(mine.boxes_xywh[k].tolist(), abs=0.006)
            assert t["class"] == int(mine.classes[k])
