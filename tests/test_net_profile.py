"""benchmarks/net_profile.py: onnxruntime's per-node profile of a contract model, as shares."""
from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from benchmarks import net_profile  # noqa: E402


def test_shares_of_the_bundled_int8_model_add_up(tmp_path: Path, capsys) -> None:
    out = tmp_path / "profile.md"
    assert net_profile.main([str(REPO / "models" / "amot-synth-s-int8.onnx"), "--runs", "2", "--input-size", "320x192",
                             "--out", str(out)]) == 0
    text = out.read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"
    op_rows = text.split("\n\n")[1].splitlines()[2:]
    shares = {row.split("|")[1].strip(): float(re.search(r"([\d.]+)%", row).group(1)) for row in op_rows}
    assert abs(sum(shares.values()) - 100.0) < 0.5
    assert shares["QLinearConv"] > shares.get("Resize", 0.0)   # the int8 convs dominate
    assert "at 320x192" in text


def test_a_missing_model_is_one_line(capsys) -> None:
    assert net_profile.main(["nope.onnx"]) == 1
    assert capsys.readouterr().err.strip() == "error: nope.onnx: no such file"
