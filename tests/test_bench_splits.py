"""benchmarks/common.py: the fixed split, ``--split-seeds`` for new scenes, and where each
split's data go (a new seed never reuses the fixed split's folder)."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from benchmarks import common
from benchmarks.peers_export import NpzSink


def _args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    common.add_common_args(ap)
    return ap.parse_args(argv)


def test_fixed_split_unless_seeds_are_given() -> None:
    fixed = common.args_splits(_args(["--frames", "5", "--num-seqs", "2"]))
    assert [(s.name, s.preset, s.seed, s.num_seqs, s.frames) for s in fixed] == [
        ("uav", "uav", 2000, 2, 5), ("hard", "hard", 3000, 2, 5)]
    new = common.args_splits(_args(["--split-seeds", "hard=3100", "--splits", "hard"]))
    assert [(s.name, s.seed) for s in new] == [("hard", 3100)]
    both = common.args_splits(_args(["--split-seeds", "uav=2100, hard=3100"]))
    assert [s.seed for s in both] == [2100, 3100]


@pytest.mark.parametrize("bad", ["easy=5", "uav", "uav=x", "hard=3.5", "uav=-1"])
def test_bad_split_seeds_are_a_one_line_usage_error(bad: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _args(["--split-seeds", bad])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--split-seeds" in err and "NAME=SEED" in err and "Traceback" not in err


def test_a_new_seed_gets_its_own_data_folder(tmp_path) -> None:
    fixed = common.Split("uav", "uav", 2000, 1, 2)
    new = common.Split("uav", "uav", 2100, 1, 2)
    seqs_fixed = common.ensure_split(tmp_path, fixed)
    seqs_new = common.ensure_split(tmp_path, new)
    assert (tmp_path / "uav-n1-f2" / "split.json").is_file()
    marker = json.loads((tmp_path / "uav-s2100-n1-f2" / "split.json").read_text())
    assert marker["seed"] == 2100 and marker["sequences"] == ["synth-uav-s2100-00"]
    assert [s.name for s in seqs_fixed] == ["synth-uav-s2000-00"]
    assert [s.name for s in seqs_new] == ["synth-uav-s2100-00"]
    assert seqs_new[0].num_frames == 2 and len(seqs_new[0].gt) > 0
    # the fixed split's folder is still the fixed split's
    assert json.loads((tmp_path / "uav-n1-f2" / "split.json").read_text())["seed"] == 2000


def test_npz_sink_drops_the_files_of_an_earlier_run(tmp_path) -> None:
    (tmp_path / "synth-uav-s2000-00.npz").write_bytes(b"old run")
    np.save(tmp_path / "keep.npy", np.zeros(1))
    NpzSink(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.npy"]


def test_results_md_goes_into_a_named_out_folder_not_beside_it(tmp_path, monkeypatch) -> None:
    """run_all with ``--out DIR`` writes DIR/RESULTS.md (with DIR's tables), never DIR/../RESULTS.md,
    which may be anyone's file; only the default --out rebuilds benchmarks/RESULTS.md."""
    from benchmarks import run_all

    out = tmp_path / "mine"
    out.mkdir()
    (out / "ablation.md").write_text("## Ablation table\n")
    beside = tmp_path / "RESULTS.md"
    beside.write_text("someone else's file\n")
    monkeypatch.setattr(common, "machine_info", lambda: {"nproc": 2, "cpu": "test CPU", "loadavg_1_5_15": [0.0] * 3,
                                                           "loaded_by_training_job": False})
    path = run_all.rebuild_results_md(out, "quick", ["--out", str(out)], {"total": 60.0})
    assert path == out / "RESULTS.md"
    text = path.read_text()
    assert "## Ablation table" in text and "<!-- discussion -->" in text and "test CPU" in text
    assert beside.read_text() == "someone else's file\n"
