"""amot synth: determinism, ground-truth validity, what the presets make hard, the CLI."""
from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import run_amot
from amot_cli.io.mot_text import read_mot
from amot_cli.synth import SyntheticScene, get_preset, iter_sequence
from amot_cli.synth.world import PALETTE_BGR
from amot_cli.synth.writer import write_sequences

SMALL = (320, 192)


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_seed_gives_identical_files(tmp_path: Path) -> None:
    a = write_sequences(tmp_path / "a", 2, 6, seed=11, preset="hard", size=SMALL)
    b = write_sequences(tmp_path / "b", 2, 6, seed=11, preset="hard", size=SMALL)
    c = write_sequences(tmp_path / "c", 1, 6, seed=12, preset="hard", size=SMALL)
    assert [s.name for s in a] == [s.name for s in b]
    for sa, sb in zip(a, b):
        assert _digest(sa.path) == _digest(sb.path)
    assert (c[0].path / "gt" / "gt.txt").read_bytes() != (a[0].path / "gt" / "gt.txt").read_bytes()
    assert a[0].path.name != a[1].path.name


def test_ground_truth_is_valid_mot(tmp_path: Path) -> None:
    (seq,) = write_sequences(tmp_path, 1, 20, seed=3, preset="hard", size=(640, 360))
    gt = read_mot(seq.path / "gt" / "gt.txt")
    assert set(np.unique(gt.frames)) <= set(range(1, 21))
    targets = gt.ids > 0
    assert set(np.unique(gt.classes[targets])) <= {1, 4, 5, 6, 9}
    assert np.all(gt.classes[~targets] == 0) and np.all(gt.scores[~targets] == 0)  # ignored regions
    b = gt.boxes_xywh
    assert np.all(b[:, 2:] > 0) and np.all(b[:, :2] >= 0)
    assert np.all(b[:, 0] + b[:, 2] <= 640 + 1e-6) and np.all(b[:, 1] + b[:, 3] <= 360 + 1e-6)
    # flag 0 exactly for objects below the preset's visibility threshold
    min_vis = get_preset("hard").min_visibility
    np.testing.assert_array_equal(gt.scores[targets] == 1, gt.visibility[targets] >= min_vis)
    for f in np.unique(gt.frames):  # ids unique within a frame, one class per id
        ids = gt.ids[(gt.frames == f) & targets]
        assert len(ids) == len(np.unique(ids))
    for i in np.unique(gt.ids[targets]):
        assert len(np.unique(gt.classes[gt.ids == i])) == 1
    ini = (seq.path / "seqinfo.ini").read_text()
    assert "seqLength=20" in ini and "imWidth=640" in ini and "frameRate=30" in ini
    assert len(list((seq.path / "img1").glob("*.jpg"))) == 20


def _stats(preset: str, seed: int, frames: int = 150) -> dict[str, float]:
    shifts, counts, hidden_runs, jumps = [], [], 0, 0
    last_seen: dict[int, tuple[int, float]] = {}
    for f in iter_sequence(preset, seed, frames, render=False):
        shifts.append(f.camera_shift_px)
        jumps += f.camera_jumped
        counts.append(len(f.ids))
        for i, v in zip(f.ids.tolist(), f.visibility.tolist()):
            prev = last_seen.get(i)
            if prev and prev[1] < 0.25 <= v and f.frame - prev[0] == 1:
                hidden_runs += 1  # reappears after being hidden
            last_seen[i] = (f.frame, v)
    return {"max_shift": max(shifts), "objects": float(np.mean(counts)), "reappear": hidden_runs,
            "jumps": jumps}


def test_presets_scale_the_difficulty() -> None:
    easy, uav, hard = (_stats(p, 21) for p in ("easy", "uav", "hard"))
    assert easy["objects"] < uav["objects"] < hard["objects"]
    assert easy["max_shift"] < 10 and easy["jumps"] == 0  # smooth pan only
    assert hard["jumps"] > 0 and hard["max_shift"] > 20  # sudden camera jumps (large inter-frame displacement)
    assert hard["reappear"] > 0  # occluders hide objects that come back
    hard_cfg, easy_cfg = get_preset("hard"), get_preset("easy")
    assert hard_cfg.num_body_colours < easy_cfg.num_body_colours  # more look-alikes
    scene = SyntheticScene(hard_cfg, 4)
    nearest = np.argmin(np.linalg.norm(scene.traffic.colour[:, None] - PALETTE_BGR[None], axis=2), axis=1)
    assert len(np.unique(nearest)) == hard_cfg.num_body_colours == 2  # look-alikes: told apart by markings


def test_ground_truth_is_the_same_without_drawing() -> None:
    """``render=False`` (ground truth only) gives the rendered scene's ground truth, camera
    moves included: the blur and noise draw from their own generator (renderer version 4 drew
    them from the scene's, so the traffic and the camera's jumps parted after frame 1)."""
    drawn = iter_sequence("hard", 5, 30, size=SMALL)
    bare = iter_sequence("hard", 5, 30, size=SMALL, render=False)
    blurred = 0
    for a, b in zip(drawn, bare):
        assert b.image_bgr is None and a.image_bgr is not None
        assert np.array_equal(a.ids, b.ids) and np.array_equal(a.boxes_xywh, b.boxes_xywh)
        assert np.array_equal(a.visibility, b.visibility)
        assert (a.camera_shift_px, a.camera_jumped) == (b.camera_shift_px, b.camera_jumped)
        blurred += a.motion_blur_px > 0
    assert blurred > 0   # the drawing did draw random effects


@pytest.mark.parametrize("preset", ["uav", "hard"])
def test_camera_moves_smoothly_except_at_its_jumps(preset: str) -> None:
    """Between frames the view moves a few px (pan, rotation, zoom) unless ``camera_jumped``
    says a sudden jump moved it. Renderer version 4 started four of these five ``uav`` scenes
    (the fixed benchmark split's seeds) outside the camera's range, so frame 2 moved 51-80 px
    with no jump: every tracker met a jump on its first association."""
    from amot_cli.synth.writer import sequence_seed
    for k in range(5):
        frames = list(iter_sequence(preset, sequence_seed(2000, k), 40, render=False))
        smooth = [f.camera_shift_px for f in frames if not f.camera_jumped]
        assert max(smooth) < 10.0, (k, max(smooth))
        assert all(f.camera_shift_px > 10.0 for f in frames if f.camera_jumped)


def test_frames_say_whether_they_are_motion_blurred() -> None:
    """``motion_blur_px`` records the renderer's blur: its kernel length in the preset's range,
    0 on sharp frames; about ``blur_prob`` of ``hard``'s frames are blurred."""
    hard = get_preset("hard")
    lengths = [f.motion_blur_px for f in iter_sequence(hard, 5, 60, size=SMALL)]
    assert all(k == 0 or (5 <= k <= 11 and k % 2 == 1) for k in lengths)
    assert 0.15 < np.mean(np.array(lengths) > 0) < 0.45      # blur_prob 0.3
    assert SyntheticScene(hard, 3, size=SMALL).next_frame(render=False).motion_blur_px == 0
    # the same draws with a 1-px kernel (no blur) and a 9-px one: only the pixels' sharpness differs
    cfg = hard.with_overrides(blur_prob=1.0, noise_std=0.0)
    one, nine = (SyntheticScene(cfg.with_overrides(blur_px=(k, k)), 6, size=SMALL).next_frame() for k in (1, 9))
    assert (one.motion_blur_px, nine.motion_blur_px) == (1, 9)
    sharpness = [cv2.Laplacian(cv2.cvtColor(f.image_bgr, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var() for f in (one, nine)]
    assert sharpness[1] < 0.5 * sharpness[0]
    assert np.array_equal(one.boxes_xywh, nine.boxes_xywh)


def test_objects_move_turn_and_stop() -> None:
    scene = SyntheticScene(get_preset("uav"), 8)
    start_pos = scene.traffic.pos.copy()
    start_dir = scene.traffic.dir_idx.copy()
    stopped = np.zeros(len(start_pos), bool)
    for _ in range(300):
        scene.next_frame(render=False)
        stopped |= (scene.traffic.cur_speed == 0) & ~scene.traffic.static
    n = min(len(start_pos), len(scene.traffic.pos))
    moved = np.linalg.norm(scene.traffic.pos[:n] - start_pos[:n], axis=1)
    assert np.median(moved) > 20
    assert np.any(scene.traffic.dir_idx[:n] != start_dir[:n])  # turns at intersections
    assert stopped.any()


def test_synth_cli_writes_layout_and_h264_video(tmp_path: Path) -> None:
    import imageio_ffmpeg

    assert run_amot(["synth", tmp_path, "--num-seqs", "1", "--frames", "7", "--seed", "2", "--size", "320x192",
                     "--video", "--quiet"]) == 0
    seq = tmp_path / "synth-uav-s2-00"
    assert (seq / "gt" / "gt.txt").is_file() and (seq / "seqinfo.ini").is_file()
    video = tmp_path / "synth-uav-s2-00.mp4"
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert frames == 7
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(video)], capture_output=True, text=True)
    assert "h264" in probe.stderr and "yuv420p" in probe.stderr


@pytest.mark.parametrize("args, message", [
    (["--size", "12x7"], "--size 12x7: width and height must be at least 64"),
    (["--size", "320"], "expected WIDTHxHEIGHT"),
    (["--size", "720x1280"], "did you mean 1280x720"),       # the HEIGHTxWIDTH mistake
    (["--preset", "nope"], "nope"),
])
def test_synth_cli_bad_arguments(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    assert run_amot(["synth", tmp_path / "o", "--frames", "2"] + args) == 2
    assert message in capsys.readouterr().err


def test_synth_refuses_to_overwrite(tmp_path: Path, capsys) -> None:
    args = ["synth", str(tmp_path), "--frames", "2", "--size", "320x192", "--quiet"]
    assert run_amot(args) == 0
    assert run_amot(args) == 2 and "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("preset", ["easy", "uav", "hard"])
@pytest.mark.parametrize("size", [(64, 64), (160, 120), (256, 144)])
def test_smallest_sizes_make_scenes(preset: str, size: tuple[int, int]) -> None:
    """Every size --size accepts makes a scene: a world too small for the road spacing gets
    one road across it, and parking lots (hard) need a horizontal road (these seeds had none)."""
    for seed in range(3):
        frames = list(iter_sequence(preset, seed, 2, size))
        assert len(frames) == 2


def test_unforeseen_os_error_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    """The entry point's last guard: a file-system error no check foresaw (here a full disk while
    writing) is one line naming the file, exit code 2, no traceback."""
    import errno

    import amot_cli.synth.writer as writer

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "o" / "img1" / "000001.jpg"))

    monkeypatch.setattr(writer, "write_sequences", full_disk)
    assert run_amot(["synth", tmp_path / "o", "--frames", "2", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"amot: error: {tmp_path / 'o' / 'img1' / '000001.jpg'}: No space left on device"]


def _rect(x1: float, y1: float, x2: float, y2: float) -> np.ndarray:
    return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], np.float64)


def test_drawn_over_counts_the_body_points_under_later_objects() -> None:
    from amot_cli.synth.render import draw_order, drawn_over

    # A (0,0)-(10,4): its sample points sit at x = 1, 3, 5, 7, 9 and y = 0.4, 1.2, 2, 2.8, 3.6
    polys = np.stack([_rect(0, 0, 10, 4),        # A, vehicle, drawn first
                      _rect(5.5, -1, 15, 5),     # B, vehicle drawn after A: covers A's x = 7, 9 columns
                      _rect(-1, -1, 11, 1.6),    # C, a pedestrian: drawn after every vehicle, covers y = 0.4, 1.2 rows
                      _rect(900, 900, 910, 904)])  # D, out of view: never drawn
    upright = np.array([False, False, True, False])
    order = draw_order(polys, upright, (100, 100))
    assert order == [0, 1, 2]
    over = drawn_over(polys, order).reshape(4, 5, 5)      # rows along the width axis, columns along the length
    expect_a = np.zeros((5, 5), bool)
    expect_a[:, 3:] = True          # under B
    expect_a[:2, :] = True          # under C
    np.testing.assert_array_equal(over[0], expect_a)
    # B's points at x = 6.45, 8.35, 10.25, 12.15, 14.05 and y = -0.4, 0.8, 2, 3.2, 4.4: under C
    # (y <= 1.6, x <= 11) are rows y = -0.4, 0.8 and columns x = 6.45, 8.35, 10.25
    expect_b = np.zeros((5, 5), bool)
    expect_b[:2, :3] = True
    np.testing.assert_array_equal(over[1], expect_b)
    assert not over[2].any() and not over[3].any()        # nothing after C; D is not drawn


def test_visibility_counts_vehicles_painted_over_a_vehicle() -> None:
    """The ground truth's visibility agrees with the pixels: a vehicle that the drawing order
    paints over entirely leaves none of its body colour in the frame, and is flagged too hidden;
    one that nothing covers shows its body. The traffic no longer lets vehicles drive through
    each other, so a bus is put over a car by hand."""
    from amot_cli.synth.render import draw_frame

    cfg = get_preset("hard").with_overrides(noise_std=0.0, blur_prob=0.0, illumination_amp=0.0, num_trees=0,
                                            num_bridges=0)
    scene = SyntheticScene(cfg, 17)
    tr = scene.traffic
    for _ in range(5):
        scene.next_frame(render=False)
    polys, upright = scene.frame_polygons()
    w, h = scene.size
    in_image = (polys[..., 0].min(1) >= 0) & (polys[..., 1].min(1) >= 0) & (polys[..., 0].max(1) < w) \
        & (polys[..., 1].max(1) < h)
    static, over = scene.hidden_body_points(polys, upright)
    assert not static.any()                           # no trees, no bridges
    cars = np.flatnonzero(~over.any(1) & (tr.classes == 4) & in_image)
    i, free = int(cars[0]), int(cars[-1])
    j = int(np.flatnonzero((tr.classes == 9) & (np.arange(len(tr.ids)) > i))[0])   # a bus, drawn after car i
    tr.pos[j], tr.heading[j] = tr.pos[i], tr.heading[i]
    polys, upright = scene.frame_polygons()
    ids, _, _, vis, _ = scene._annotate(polys, upright)
    static, over = scene.hidden_body_points(polys, upright)
    assert over[i].all() and not over[free].any()
    assert vis[ids == tr.ids[i]].tolist() == [0.0] and 0.0 < cfg.min_visibility
    magenta = np.array([255.0, 0.0, 255.0])
    for k in (i, free):
        tr.colour[k], tr.marking[k] = magenta, -1
    image, _ = draw_frame(scene, scene._prev_matrix, polys, upright, np.ones(len(polys), bool))
    body = np.all(image == magenta.astype(np.uint8), axis=2)

    def body_px(j: int) -> int:
        x1, y1 = np.floor(polys[j].min(0)).astype(int)
        x2, y2 = np.ceil(polys[j].max(0)).astype(int)
        return int(body[max(y1, 0):max(y2, 0), max(x1, 0):max(x2, 0)].sum())

    x, y = polys[free, :, 0], polys[free, :, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert body_px(free) > 0.4 * area      # an uncovered car shows its body colour (roof, glass: not)
    assert body_px(i) <= 2                 # a covered one: at most an edge pixel


def test_a_tree_hides_the_upright_figure_it_is_painted_over() -> None:
    """Pedestrians are drawn upright from their ground point, and trees are painted over every
    body, so visibility follows the figure in the image, not the ground point: a pedestrian
    whose feet stand just below a canopy's lower edge is painted over (too hidden to evaluate),
    one whose feet are just inside its upper edge shows its whole torso (visible). Both are
    checked against the drawn pixels."""
    from amot_cli.synth.render import draw_frame

    cfg = get_preset("hard").with_overrides(noise_std=0.0, blur_prob=0.0, illumination_amp=0.0, num_bridges=0)
    scene = SyntheticScene(cfg, 5)
    tr = scene.traffic
    scene.next_frame(render=False)
    m = scene._prev_matrix
    zoom = float(np.hypot(m[0, 0], m[1, 0]))
    to_world = lambda xy: (np.asarray(xy, float) - m[:, 2]) @ np.linalg.inv(m[:, :2]).T  # noqa: E731
    w, h = scene.size
    centre_px = np.array([w / 2, h / 2])
    assert not len(scene.occluders.bridges_xyxy)        # the only occluder is the tree below
    trees = scene.occluders.trees_xyr
    trees[1:, :2] = -1e5                                # one tree, in the middle of the view
    trees[0, :2], trees[0, 2] = to_world(centre_px), 60.0 / zoom
    peds = np.flatnonzero(tr.classes == 1)
    below, above = int(peds[0]), int(peds[1])
    tr.pos[:] = -1e5                                    # nothing else in view
    tr.pos[below] = to_world(centre_px + (0.0, 61.0))   # feet 1 px below the canopy, body under it
    tr.pos[above] = to_world(centre_px + (0.0, -59.0))  # feet 1 px inside its top edge, body above
    polys, upright = scene.frame_polygons()
    assert polys[below, :, 1].min() < centre_px[1] + 60 - 10   # the figure reaches into the canopy
    ids, _, _, vis, _ = scene._annotate(polys, upright)
    vis_of = {int(i): float(v) for i, v in zip(ids, vis)}
    assert vis_of[int(tr.ids[below])] < cfg.min_visibility
    assert vis_of[int(tr.ids[above])] >= 0.75
    magenta = np.array([255.0, 0.0, 255.0])
    for k in (below, above):
        tr.colour[k], tr.marking[k] = magenta, -1
    image, _ = draw_frame(scene, m, polys, upright, np.ones(len(polys), bool))
    torso = np.all(image == magenta.astype(np.uint8), axis=2)

    def torso_px(k: int) -> int:
        x1, y1 = np.floor(polys[k].min(0)).astype(int)
        x2, y2 = np.ceil(polys[k].max(0)).astype(int)
        return int(torso[y1:y2, x1:x2].sum())

    assert torso_px(below) == 0
    assert torso_px(above) > 0.5 * 0.4 * float(np.prod(polys[above].max(0) - polys[above].min(0)))
