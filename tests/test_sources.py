"""Frame sources: videos, image folders, MOTChallenge/VisDrone sequences, discovery, damage."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from amot_cli.errors import AmotError
from amot_cli.io.discover import discover_sources
from amot_cli.io.sources import FrameReadError, natural_key, open_source
from amot_cli.io.video_writer import H264Writer
from amot_cli.synth.writer import write_sequences

W, H = 160, 96


def _frame(i: int, w: int = W, h: int = H) -> np.ndarray:
    rng = np.random.default_rng(i)
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    cv2.putText(img, str(i), (10, 50), cv2.FONT_HERSHEY_SIMPLEX, 1, (255, 255, 255), 2)
    return img


def _video(path: Path, n: int, fps: float = 25.0) -> Path:
    writer = H264Writer(path, fps)
    for i in range(n):
        writer.write(_frame(i))
    writer.close()
    return path


def _images(folder: Path, n: int, ext: str = ".jpg", fmt: str = "{:06d}") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / (fmt.format(i + 1) + ext)), _frame(i))
    return folder


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 8-frame MOTChallenge sequences (320x192) and their mp4s."""
    out = tmp_path_factory.mktemp("synth")
    write_sequences(out, 2, 8, 0, size=(320, 192), fps=20.0, video=True)
    return out


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _video(tmp_path_factory.mktemp("vid") / "clip.mp4", 30)


def test_video_source_and_frames(video: Path) -> None:
    src = open_source(video)
    assert (src.name, src.kind, src.num_frames, src.size) == ("clip", "video", 30, (W, H))
    assert src.fps == pytest.approx(25.0)
    frames = list(src.frames())
    assert [n for n, _ in frames] == list(range(1, 31))
    img = frames[0][1]
    assert img.dtype == np.uint8 and img.shape == (H, W, 3)


def test_decoder_threads_do_not_change_frames(video: Path) -> None:
    src = open_source(video)
    assert src.video_decode_threads() == 1                    # 160x96: one FFmpeg thread
    big = dataclasses.replace(src, size=(3840, 2160))
    assert big.video_decode_threads() == 0                    # above 1080p: FFmpeg's choice
    assert dataclasses.replace(src, decode_threads=3).video_decode_threads() == 3
    one = [f for _, f in src.frames()]
    auto = [f for _, f in dataclasses.replace(src, decode_threads=0).frames()]
    assert len(one) == len(auto) == 30
    assert all(np.array_equal(a, b) for a, b in zip(one, auto))


def test_stride_and_max_frames_numbering(video: Path, tmp_path: Path) -> None:
    src = open_source(video)
    assert [n for n, _ in src.frames(stride=4)] == [1, 5, 9, 13, 17, 21, 25, 29]
    assert [n for n, _ in src.frames(stride=4, max_frames=3)] == [1, 5, 9]
    assert [n for n, _ in src.frames(max_frames=2)] == [1, 2]
    # the strided frame is the same picture as that frame in a full decode
    full = dict(src.frames())
    assert all(np.array_equal(f, full[n]) for n, f in src.frames(stride=7))
    seq = open_source(_images(tmp_path / "seq", 10))
    assert [n for n, _ in seq.frames(stride=3)] == [1, 4, 7, 10]
    assert [n for n, _ in seq.frames(stride=3, max_frames=2)] == [1, 4]
    assert list(seq.frames(max_frames=0)) == []


def test_generator_close_releases(video: Path) -> None:
    gen = open_source(video).frames()
    next(gen)
    gen.close()  # no error, capture released in finally


def test_truncated_video_yields_then_raises(video: Path, tmp_path: Path) -> None:
    data = video.read_bytes()
    bad = tmp_path / "cut.mp4"
    bad.write_bytes(data[: int(len(data) * 0.6)])
    src = open_source(bad)  # the moov atom is at the front (+faststart): it opens
    assert src.num_frames == 30
    got: list[int] = []
    with pytest.raises(FrameReadError) as info:
        for n, _ in src.frames():
            got.append(n)
    assert got and got == list(range(1, len(got) + 1)) and len(got) < 28
    assert info.value.frame == len(got) + 1 and info.value.source == "cut"
    assert "frame" in str(info.value) and "30" in str(info.value)
    # a cut so short that no frame decodes fails at open
    tiny = tmp_path / "tiny.mp4"
    tiny.write_bytes(data[: int(len(data) * 0.05)])
    with pytest.raises(AmotError, match="not a readable video"):
        open_source(tiny)


def test_not_a_video(tmp_path: Path) -> None:
    fake = tmp_path / "notes.mp4"
    fake.write_text("this is not a video\n" * 20)
    with pytest.raises(AmotError, match="not a readable video"):
        open_source(fake)
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(AmotError, match="not a readable video"):
        open_source(tmp_path / "empty.mp4")
    (tmp_path / "junk.avi").write_bytes(bytes(range(256)) * 8)
    with pytest.raises(AmotError, match="not a readable video"):
        open_source(tmp_path / "junk.avi")


def test_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(AmotError, match="no such file"):
        open_source(tmp_path / "nope.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(AmotError, match="no video or image frames found"):
        open_source(tmp_path / "empty")
    other = tmp_path / "other"
    other.mkdir()
    (other / "readme.txt").write_text("x")
    (other / "data.csv").write_text("1,2")
    with pytest.raises(AmotError, match="no video or image frames found"):
        open_source(other)
    sources, failures = discover_sources([str(other), str(tmp_path / "empty")])
    assert sources == [] and len(failures) == 2
    assert all("no video or image frames found" in reason for _, reason in failures)


def test_image_folder_natural_order(tmp_path: Path) -> None:
    folder = tmp_path / "shots"
    folder.mkdir()
    for i in (1, 2, 10):  # f10 after f2
        cv2.imwrite(str(folder / f"f{i}.png"), _frame(i))
    (folder / "notes.txt").write_text("ignored")
    src = open_source(folder)
    assert (src.name, src.kind, src.num_frames, src.size, src.fps) == ("shots", "images", 3, (W, H), 30.0)
    assert [p.name for p in src.images] == ["f1.png", "f2.png", "f10.png"]
    assert sorted(["a10", "a2", "a1"], key=natural_key) == ["a1", "a2", "a10"]


def test_truncated_jpeg_raises_at_that_frame(tmp_path: Path) -> None:
    folder = _images(tmp_path / "seq", 5)
    victim = folder / "000004.jpg"
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])  # cv2.imread would return a grey-filled image
    got: list[int] = []
    with pytest.raises(FrameReadError) as info:
        for n, _ in open_source(folder).frames():
            got.append(n)
    assert got == [1, 2, 3] and info.value.frame == 4 and "000004.jpg" in str(info.value)
    # skipping it with the stride never reads it
    assert [n for n, _ in open_source(folder).frames(stride=2)] == [1, 3, 5]


def test_frame_size_change_raises(tmp_path: Path) -> None:
    folder = _images(tmp_path / "seq", 3)
    cv2.imwrite(str(folder / "000003.jpg"), _frame(3, 80, 48))
    with pytest.raises(FrameReadError, match="differs") as info:
        list(open_source(folder).frames())
    assert info.value.frame == 3


def test_mot_sequence(synth: Path) -> None:
    seq = synth / "synth-uav-s0-00"
    src = open_source(seq)
    assert (src.name, src.kind, src.fps, src.num_frames, src.size) == (seq.name, "mot", 20.0, 8, (320, 192))
    assert src.gt_path == seq / "gt" / "gt.txt" and src.gt_format == "mot"
    assert [n for n, _ in src.frames()] == list(range(1, 9))
    assert open_source(seq / "img1").name == seq.name  # its image dir opens the sequence


def test_mot_missing_frames(synth: Path, tmp_path: Path) -> None:
    seq = tmp_path / "short"
    shutil.copytree(synth / "synth-uav-s0-00", seq)
    (seq / "img1" / "000008.jpg").unlink()  # seqinfo says 8 frames
    with pytest.raises(FrameReadError, match="missing") as info:
        list(open_source(seq).frames())
    assert info.value.frame == 8


def test_visdrone_layout(tmp_path: Path) -> None:
    root = tmp_path / "VisDrone2019-MOT-val"
    _images(root / "sequences" / "uav0001", 4, fmt="{:07d}")
    _images(root / "sequences" / "uav0002", 3, fmt="{:07d}")
    (root / "annotations").mkdir()
    (root / "annotations" / "uav0001.txt").write_text("1,1,10,10,5,5,1,1,0,0\n")
    src = open_source(root / "sequences" / "uav0001")
    assert (src.kind, src.name, src.fps, src.num_frames) == ("visdrone", "uav0001", 30.0, 4)
    assert src.gt_path == root / "annotations" / "uav0001.txt" and src.gt_format == "visdrone"
    sources, failures = discover_sources([str(root)])
    assert failures == [] and [s.name for s in sources] == ["uav0001", "uav0002"]
    assert sources[1].gt_path is None and sources[1].gt_format is None


def test_batch_folder_mixed(synth: Path, video: Path, tmp_path: Path) -> None:
    batch = tmp_path / "batch"
    batch.mkdir()
    shutil.copy(video, batch / "good.mp4")
    (batch / "broken.mp4").write_text("not a video")
    (batch / "readme.md").write_text("ignored")
    shutil.copytree(synth / "synth-uav-s0-01", batch / "seqA")
    _images(batch / "frames", 3)
    (batch / ".hidden.partial").mkdir()
    sources, failures = discover_sources([str(batch)])
    assert [(s.name, s.kind) for s in sources] == [("frames", "images"), ("good", "video"), ("seqA", "mot")]
    assert len(failures) == 1 and failures[0][0].endswith("broken.mp4")
    assert "not a readable video" in failures[0][1] and "\n" not in failures[0][1]


def test_mot_split_root_and_synth_output(synth: Path) -> None:
    sources, failures = discover_sources([str(synth)])
    assert failures == []
    names = {(s.name, s.kind) for s in sources}
    # <seq>/ and <seq>.mp4 side by side: the sequence with gt keeps the name
    assert names == {("synth-uav-s0-00", "mot"), ("synth-uav-s0-01", "mot"),
                     ("synth-uav-s0-00-video", "video"), ("synth-uav-s0-01-video", "video")}


def test_globs_and_failures(synth: Path) -> None:
    sources, failures = discover_sources([str(synth / "*.mp4"), str(synth / "nothing*.mp4"),
                                          str(synth / "absent.mp4")])
    assert [s.name for s in sources] == ["synth-uav-s0-00", "synth-uav-s0-01"]
    assert all(s.kind == "video" for s in sources)
    assert [f[0] for f in failures] == [str(synth / "nothing*.mp4"), str(synth / "absent.mp4")]
    # a glob over folders expands each
    sources, _ = discover_sources([str(synth / "synth-*")])
    assert len(sources) == 4


def test_duplicate_names_and_same_path(video: Path, tmp_path: Path) -> None:
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(video, tmp_path / sub / "clip.mp4")
    sources, failures = discover_sources([str(tmp_path / "a"), str(tmp_path / "b"),
                                          str(tmp_path / "a" / "clip.mp4")])
    assert failures == []
    assert [s.name for s in sources] == ["clip", "clip-b"]
    assert len({s.name for s in sources}) == len(sources)


def test_frame_read_error_pickles() -> None:
    import pickle

    err = pickle.loads(pickle.dumps(FrameReadError("seq", 7, "truncated")))
    assert (err.source, err.frame, str(err)) == ("seq", 7, "seq: frame 7: truncated")
    assert isinstance(err, AmotError)


def test_non_ascii_paths(video: Path, tmp_path: Path) -> None:
    folder = _images(tmp_path / "vidéo" / "séquence 帧", 2)
    assert [n for n, _ in open_source(folder).frames()] == [1, 2]
    clip = tmp_path / "vidéo" / "клип.mp4"
    shutil.copy(video, clip)
    src = open_source(clip)
    assert src.name == "клип" and next(iter(src.frames()))[0] == 1
