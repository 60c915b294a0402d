"""``amot eval`` through click, and its one-line errors through ``main()``."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from amot_cli.cli import cli, main

FIXTURES = Path(__file__).parent / "fixtures" / "metrics"


def test_eval_prints_table_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "res" / "metrics.json"
    result = CliRunner().invoke(cli, ["eval", str(FIXTURES / "mot"), str(FIXTURES / "mot_pred"),
                                      "--json", str(out)])
    assert result.exit_code == 0, result.output
    header = next(line for line in result.output.splitlines() if line.startswith("sequence"))
    assert header.split()[1:] == ["HOTA", "DetA", "AssA", "MOTA", "MOTP", "IDF1", "IDP", "IDR",
                                  "MT", "ML", "FP", "FN", "IDs", "Frag"]
    campus = next(line for line in result.output.splitlines() if line.startswith("TUD-Campus"))
    assert campus.split()[1:7:3] == ["39.140", "52.646"] and "55.766" in campus
    data = json.loads(out.read_text())
    assert data["format"] == "mot"
    assert data["combined"]["all"]["IDSW"] == 14
    assert data["sequences"]["TUD-Campus"]["all"]["MOTA"] == pytest.approx(0.52646, abs=1e-5)


def test_eval_visdrone_root_and_single_file() -> None:
    runner = CliRunner()
    result = runner.invoke(cli, ["eval", str(FIXTURES / "visdrone"),
                                 str(FIXTURES / "visdrone_pred")])
    assert result.exit_code == 0, result.output
    assert "format: visdrone" in result.output and "CLASS_AVG" in result.output
    result = runner.invoke(cli, ["eval", str(FIXTURES / "mot" / "TUD-Campus" / "gt" / "gt.txt"),
                                 str(FIXTURES / "mot_pred" / "TUD-Campus.txt")])
    assert result.exit_code == 0 and "TUD-Campus" in result.output


def test_missing_prediction_warns_extra_prediction_fails(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    pred = tmp_path / "pred"
    pred.mkdir()
    shutil.copy(FIXTURES / "mot_pred" / "TUD-Campus.txt", pred)
    main(["eval", str(FIXTURES / "mot"), str(pred)])
    err = capsys.readouterr().err
    assert "warning: no prediction file for sequence TUD-Stadtmitte" in err
    shutil.copy(FIXTURES / "mot_pred" / "TUD-Campus.txt", pred / "Other.txt")
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(FIXTURES / "mot"), str(pred)])
    assert exc.value.code == 2
    assert "predictions without ground truth: Other" in capsys.readouterr().err


def test_bad_file_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "pred.txt"
    bad.write_text("1,1,10,10,5,5,1,-1,-1,-1\n1,2,10,10,5\n")
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(FIXTURES / "mot" / "TUD-Campus"), str(bad)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == f"amot: error: {bad}:2: expected 6 to 10 columns, got 5"
    assert "Traceback" not in err


def test_empty_gt_is_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt = tmp_path / "gt.txt"
    gt.write_text("")
    with pytest.raises(SystemExit):
        main(["eval", str(gt), str(FIXTURES / "mot_pred" / "TUD-Campus.txt")])
    assert "ground truth is empty" in capsys.readouterr().err


def test_prediction_folder_matching_no_sequence_is_an_error(tmp_path: Path, capsys) -> None:
    (tmp_path / "preds").mkdir()
    with pytest.raises(SystemExit) as exc:  # a gate must not pass on nothing evaluated
        main(["eval", str(FIXTURES / "mot"), str(tmp_path / "preds"), "--max", "IDs=0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"amot: error: {tmp_path / 'preds'}: no prediction file for any of the 2 sequence(s) "
                   "(expected <seq>.txt, e.g. TUD-Campus.txt)")


def test_visdrone_predictions_without_classes_are_warned_about(tmp_path: Path, capsys) -> None:
    preds = tmp_path / "pv"
    preds.mkdir()
    for f in (FIXTURES / "visdrone_pred").glob("*.txt"):  # class column set to -1 (class-agnostic)
        rows = [line.split(",") for line in f.read_text().splitlines()]
        (preds / f.name).write_text("".join(",".join(r[:7] + ["-1"] + r[8:]) + "\n" for r in rows))
    main(["eval", str(FIXTURES / "visdrone"), str(preds)])  # returns: exit code 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("amot: warning: ")]
    assert len(warnings) == 2
    assert all("rows is of a class evaluated under --format visdrone (class ids found: -1)" in w for w in warnings)


def test_damaged_seqinfo_is_one_line(tmp_path: Path, capsys) -> None:
    seq = tmp_path / "TUD-Campus"
    shutil.copytree(FIXTURES / "mot" / "TUD-Campus", seq)
    (seq / "seqinfo.ini").write_text("garbage")
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(seq), str(FIXTURES / "mot_pred" / "TUD-Campus.txt")])
    assert exc.value.code == 2
    assert capsys.readouterr().err == (f"amot: error: {seq / 'seqinfo.ini'}: no valid [Sequence] seqLength "
                                       "(File contains no section headers.)\n")
