"""MOTChallenge / VisDrone text readers and writers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from amot_cli.errors import InputFormatError
from amot_cli.io.mot_text import MotTable, read_mot, read_visdrone, write_mot, write_visdrone


def _table() -> MotTable:
    return MotTable(
        frames=np.array([2, 1, 1], np.int32), ids=np.array([5, 7, 3], np.int32),
        boxes_xywh=np.array([[1.5, 2.25, 10, 20], [0, 0, 3.5, 4], [100.12, 50, 8, 9]]),
        scores=np.array([0.9, 0.5, 1.0], np.float32), classes=np.array([4, 1, 9], np.int32),
        visibility=np.array([0.25, 1.0, 0.5], np.float32))


def test_mot_result_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "res.txt"
    write_mot(path, _table())
    lines = path.read_text().splitlines()
    assert lines[0] == "1,3,100.12,50,8,9,1,9,-1,-1"  # sorted by frame then id
    assert lines[1] == "1,7,0,0,3.5,4,0.5,1,-1,-1"
    back = read_mot(path)
    assert back.frames.tolist() == [1, 1, 2] and back.ids.tolist() == [3, 7, 5]
    np.testing.assert_allclose(back.boxes_xywh[2], [1.5, 2.25, 10, 20])
    assert back.classes.tolist() == [9, 1, 4]
    np.testing.assert_allclose(back.scores, [1.0, 0.5, 0.9], rtol=1e-6)
    assert not list(path.parent.glob(".*.tmp"))  # atomic write leaves no temp file


def test_mot_gt_round_trip_keeps_visibility(tmp_path: Path) -> None:
    write_mot(tmp_path / "gt.txt", _table(), kind="gt")
    back = read_mot(tmp_path / "gt.txt")
    np.testing.assert_allclose(back.visibility, [0.5, 1.0, 0.25])
    assert (tmp_path / "gt.txt").read_text().splitlines()[2] == "2,5,1.5,2.25,10,20,0.9,4,0.25"


def test_visdrone_round_trip(tmp_path: Path) -> None:
    write_visdrone(tmp_path / "seq.txt", _table())
    back = read_visdrone(tmp_path / "seq.txt")
    assert back.classes.tolist() == [9, 1, 4] and len(back) == 3
    assert (back.visibility == -1).all()
    (tmp_path / "short.txt").write_text("1,1,0,0,5,5,0.7,4\n")
    assert read_visdrone(tmp_path / "short.txt").classes.tolist() == [4]


def test_mot_short_rows_take_defaults_and_whitespace_ok(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    path.write_text("1,1,0,0,5,5\n\n2 2 1 1 4 4 0.5 3 0.8 -1\n")
    table = read_mot(path)
    assert table.scores.tolist() == [1.0, 0.5]
    assert table.classes.tolist() == [-1, 3]
    assert table.visibility[0] == -1


def test_empty_file_is_empty_table(tmp_path: Path) -> None:
    (tmp_path / "e.txt").write_text("")
    assert len(read_mot(tmp_path / "e.txt")) == 0
    assert len(MotTable.concat([MotTable.empty(), _table()])) == 3
    assert _table().select(np.array([True, False, True])).ids.tolist() == [5, 3]


@pytest.mark.parametrize("content, message", [
    ("1,1,0,0,5,5,1,1,1\n1,2,0,0\n", "bad.txt:2: expected 6 to 10 columns, got 4"),
    ("1,1,0,0,5,5,1,1,1\n\n1,2,0,zero,5,5,1,1,1\n", "bad.txt:3: not a number: 'zero'"),
    ("1,1,0,0,-5,5,1,1,1\n", "bad.txt:1: negative box width or height"),
    ("0,1,0,0,5,5,1,1,1\n", "bad.txt:1: frame must be >= 1"),
    ("1.5,1,0,0,5,5,1,1,1\n", "bad.txt:1: frame must be an integer"),
    ("1,1,nan,0,5,5,1,1,1\n", "bad.txt:1: frame, id and box must be finite numbers"),
])
def test_malformed_mot_names_file_and_line(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(InputFormatError) as err:
        read_mot(path)
    assert str(err.value).endswith(message)
    assert str(path) in str(err.value)


def test_malformed_visdrone_column_count(tmp_path: Path) -> None:
    path = tmp_path / "v.txt"
    path.write_text("1,1,0,0,5,5,1,4,0,0\n1,2,0,0,5,5,1,4,0\n")
    with pytest.raises(InputFormatError, match=r"v.txt:2: expected 8 or 10 columns, got 9"):
        read_visdrone(path)


def test_missing_file_is_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="file not found"):
        read_mot(tmp_path / "nope.txt")
