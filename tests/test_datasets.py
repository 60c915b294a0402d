"""Training data loaders against hand-written annotation files in the VisDrone-MOT, UAVDT and
MOTChallenge layouts (ignored regions and malformed lines included), and the synth writers."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from amot_cli.errors import AmotError, InputFormatError
from amot_cli.io.mot_text import read_mot
from amot_cli.synth.writer import write_sequences
from export.datasets import detect_layout, open_data_dir


def _images(folder: Path, names: list[str], hw: tuple[int, int] = (48, 64)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        cv2.imwrite(str(folder / n), np.full((*hw, 3), 90, np.uint8))


def _visdrone(root: Path, rows: str, frames: int = 3) -> Path:
    _images(root / "sequences" / "uav0001", [f"{k:07d}.jpg" for k in range(1, frames + 1)])
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    (root / "annotations" / "uav0001.txt").write_text(rows)
    return root


VISDRONE_ROWS = """\
1,1,10,12,8,6,1,4,0,0
1,2,30,5,4,9,1,1,1,2
1,0,40,20,20,10,0,0,0,0
1,7,0,30,5,5,0,5,0,1
2,1,12,12,8,6,1,4,0,1
2,3,50,2,6,6,1,11,0,0
"""


def test_visdrone_loader_hand_values(tmp_path: Path) -> None:
    src = open_data_dir(_visdrone(tmp_path, VISDRONE_ROWS))
    (seq,) = src.sequences
    assert seq.frames == [1, 2, 3] and src.name.startswith("visdrone:")
    f1 = seq.labels[1]
    np.testing.assert_array_equal(f1.ids, [1, 2])
    np.testing.assert_array_equal(f1.classes, [4, 1])
    np.testing.assert_allclose(f1.boxes_xywh, [[10, 12, 8, 6], [30, 5, 4, 9]])
    np.testing.assert_allclose(f1.visibility, [1.0, 0.35 * 0.75], rtol=1e-6)  # heavy occlusion x truncated
    # category 0 region and the score-0 van are ignored regions
    np.testing.assert_allclose(f1.ignore_xywh, [[40, 20, 20, 10], [0, 30, 5, 5]])
    f2 = seq.labels[2]
    np.testing.assert_array_equal(f2.ids, [1])
    np.testing.assert_allclose(f2.visibility, [0.75])
    np.testing.assert_allclose(f2.ignore_xywh, [[50, 2, 6, 6]])  # category 11 "others"
    assert 3 not in seq.labels
    fr = seq.frame(3)  # an unannotated frame: its image, no objects
    assert fr.image_bgr.shape == (48, 64, 3) and len(fr.ids) == 0


@pytest.mark.parametrize("rows, line, message", [
    ("1,1,10,12,8,6,1,4,0,0\n1,2,30,5,4,9,1,12,0,0\n", 2, "category must be an integer 0..11"),
    ("1,1,10,12,8,6,1,4,0,0\n\n1,2,30,5,4,9,1,4,0\n", 3, "expected 10 columns, got 9"),
    ("1,1,10,12,8,6,1,4,0,3\n", 1, "occlusion must be one of [0, 1, 2]"),
    ("1,1,10,12,8,6,2,4,0,0\n", 1, "score must be 0 or 1"),
    ("1,1,10,12,8,6,1,4,0,0\n5,1,10,12,8,6,1,4,0,0\n", 2, "frame has no image"),
    ("1,1,10,12,8,6,1,4,0,0\n1,1,11,12,8,6,1,4,0,0\n", 2, "id 1 occurs twice in frame 1"),
    ("1,1,10,12,-8,6,1,4,0,0\n", 1, "negative box width"),
    ("1,x,10,12,8,6,1,4,0,0\n", 1, "not a number"),
])
def test_visdrone_malformed_lines_name_file_and_line(tmp_path: Path, rows: str, line: int, message: str) -> None:
    root = _visdrone(tmp_path, rows)
    with pytest.raises(InputFormatError) as exc:
        open_data_dir(root)
    text = str(exc.value)
    assert text.startswith(f"{root / 'annotations' / 'uav0001.txt'}:{line}: ") and message in text


def test_a_sequence_without_annotations_is_an_error(tmp_path: Path) -> None:
    root = _visdrone(tmp_path, VISDRONE_ROWS)
    _images(root / "sequences" / "uav0002", ["0000001.jpg"])
    with pytest.raises(AmotError, match="uav0002 has no annotation file"):
        open_data_dir(root)
    with pytest.raises(AmotError, match="not a VisDrone-MOT .* UAVDT .* or MOTChallenge"):
        detect_layout(tmp_path / "sequences")


def test_annotations_without_images_are_an_error(tmp_path: Path) -> None:
    root = _visdrone(tmp_path, VISDRONE_ROWS)
    (root / "annotations" / "uav0003.txt").write_text(VISDRONE_ROWS)
    with pytest.raises(AmotError) as exc:
        open_data_dir(root)
    assert str(exc.value) == (f"{root / 'annotations' / 'uav0003.txt'}: no image folder "
                              f"{root / 'sequences' / 'uav0003'}")


def _uavdt(root: Path, whole: str, ignore: str | None) -> Path:
    _images(root / "UAV-benchmark-M" / "M0101", [f"img{k:06d}.jpg" for k in (1, 2)])
    (root / "GT").mkdir(parents=True)
    (root / "GT" / "M0101_gt_whole.txt").write_text(whole)
    if ignore is not None:
        (root / "GT" / "M0101_gt_ignore.txt").write_text(ignore)
    return root


def test_uavdt_loader_hand_values(tmp_path: Path) -> None:
    root = _uavdt(tmp_path, "1,4,1,2,10,8,1,1,1\n1,9,20,2,30,10,2,3,3\n2,4,2,2,10,8,3,4,2\n",
                  "1,-1,40,30,10,10,-1,-1,-1\n")
    assert detect_layout(root) == "uavdt"
    (seq,) = open_data_dir(root).sequences
    assert seq.categories == frozenset({4, 6, 9})  # no pedestrian/van supervision from UAVDT
    f1, f2 = seq.labels[1], seq.labels[2]
    np.testing.assert_array_equal(f1.classes, [4, 9])
    np.testing.assert_allclose(f1.visibility, [1.0, 0.5 * 0.85], rtol=1e-6)
    np.testing.assert_allclose(f1.ignore_xywh, [[40, 30, 10, 10]])
    np.testing.assert_array_equal(f2.classes, [6])
    np.testing.assert_allclose(f2.visibility, [0.15 * 0.6], rtol=1e-6)
    assert len(f2.ignore_xywh) == 0


def test_uavdt_malformed(tmp_path: Path) -> None:
    root = _uavdt(tmp_path, "1,4,1,2,10,8,1,1,1\n1,5,1,2,10,8,1,1,4\n", None)
    with pytest.raises(InputFormatError, match=r"M0101_gt_whole.txt:2: category \(car 1, truck 2, bus 3\) must be one of"):
        open_data_dir(root)


def _mot(root: Path, gt: str) -> Path:
    _images(root / "seq1" / "img1", ["000001.jpg", "000002.jpg"])
    (root / "seq1" / "gt").mkdir()
    (root / "seq1" / "gt" / "gt.txt").write_text(gt)
    return root


def test_mot_loader_visdrone_and_mot17_classes(tmp_path: Path) -> None:
    gt = "1,1,5,5,10,10,1,4,0.8\n1,2,20,5,10,10,0,1,0.1\n1,-1,30,30,8,8,0,0,1\n2,1,6,5,10,10,1,-1,-1\n"
    (seq,) = open_data_dir(_mot(tmp_path / "a", gt)).sequences
    np.testing.assert_array_equal(seq.labels[1].ids, [1])
    np.testing.assert_allclose(seq.labels[1].visibility, [0.8], rtol=1e-6)
    np.testing.assert_allclose(seq.labels[1].ignore_xywh, [[20, 5, 10, 10], [30, 30, 8, 8]])
    np.testing.assert_array_equal(seq.labels[2].classes, [1])  # class -1 (MOT15/16): pedestrian
    np.testing.assert_allclose(seq.labels[2].visibility, [1.0])
    mot17 = "1,1,5,5,10,10,1,1,0.9\n1,2,20,5,10,10,1,3,1\n1,3,40,5,5,5,1,8,1\n"
    (seq,) = open_data_dir(_mot(tmp_path / "b", mot17), mot_classes="mot17").sequences
    np.testing.assert_array_equal(seq.labels[1].classes, [1, 4])  # pedestrian, car
    np.testing.assert_allclose(seq.labels[1].ignore_xywh, [[40, 5, 5, 5]])  # distractor
    with pytest.raises(InputFormatError, match=r"gt.txt:2: visibility must be in \[0, 1\]"):
        open_data_dir(_mot(tmp_path / "c", "1,1,5,5,10,10,1,4,0.8\n1,2,5,5,10,10,1,4,1.5\n"))


def test_synth_layouts_carry_the_same_ground_truth(tmp_path: Path) -> None:
    size = (320, 192)
    (mot,) = write_sequences(tmp_path / "m", 1, 4, seed=21, preset="hard", size=size)
    (vd,) = write_sequences(tmp_path / "v", 1, 4, seed=21, preset="hard", size=size, layout="visdrone")
    (ua,) = write_sequences(tmp_path / "u", 1, 4, seed=21, preset="hard", size=size, layout="uavdt")
    assert vd.path == tmp_path / "v" / "sequences" / mot.name and (vd.path / "0000004.jpg").exists()
    assert (tmp_path / "u" / "UAV-benchmark-M" / mot.name / "img000004.jpg").exists()
    gt = read_mot(mot.path / "gt" / "gt.txt")
    seq_v = open_data_dir(tmp_path / "v").sequences[0]
    seq_u = open_data_dir(tmp_path / "u").sequences[0]
    seq_m = open_data_dir(tmp_path / "m").sequences[0]
    for frame in range(1, 5):
        rows = gt.select(gt.frames == frame)
        evaluated = (rows.scores > 0) & (rows.ids > 0)
        for seq in (seq_v, seq_m):
            lab = seq.labels[frame]
            np.testing.assert_array_equal(np.sort(lab.ids), np.sort(rows.ids[evaluated]))
            assert len(lab.ignore_xywh) == int((~evaluated).sum())
        vehicles = evaluated | ((rows.ids > 0) & (rows.scores == 0))
        vehicles &= np.isin(rows.classes, (4, 5, 6, 9))
        lab = seq_u.labels[frame]
        np.testing.assert_array_equal(np.sort(lab.ids), np.sort(rows.ids[vehicles]))
        assert set(lab.classes.tolist()) <= {4, 6, 9}  # vans are cars in UAVDT
        assert len(lab.ignore_xywh) == int((rows.classes == 0).sum())
