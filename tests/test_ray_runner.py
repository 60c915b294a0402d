"""``amot track --ray`` on a real two-node Ray cluster on loopback, compared with a local run.

The cluster, the driver and every amot command run in ``tests/ray_scenario.py`` inside a
private network + PID namespace (``unshare -n -p -f --mount-proc``, needs root): Ray binds
to the machine's network interface even when told 127.0.0.1, and there the only interface
is loopback, so no test packet leaves the machine; leaving the namespace ends every Ray
process. The reference is ``amot track`` without ``--ray`` on the same files, same threads.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import make_contract_model, run_amot
from amot_cli.runners.shipping import ModelBlob, fingerprint, pack_source, unpack_source, visible_here
from amot_cli.errors import AmotError
from amot_cli.io.sources import open_source
from amot_cli.synth.writer import write_sequences

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = ["unshare", "-n", "-p", "-f", "--mount-proc"]


def _clip(work: Path, name: str, frames: int, seed: int, dest: Path) -> Path:
    seq = write_sequences(work / "gen" / name, 1, frames, seed=seed, preset="easy", size=(256, 160), video=True)[0]
    return Path(shutil.copy(work / "gen" / name / f"{seq.name}.mp4", dest / f"{name}.mp4"))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("ray")
    (work / "visible").mkdir()
    (work / "hidden").mkdir()
    _clip(work, "a", 16, 1, work / "visible")
    _clip(work, "h", 12, 2, work / "hidden")  # the workers cannot see this one: it is shipped
    _clip(work, "slow", 300, 3, work / "visible")  # long enough to be killed mid-way under load
    for i, frames in ((1, 12), (2, 12), (3, 400)):  # b3 still runs when the signal comes
        _clip(work, f"b{i}", frames, 10 + i, work / "visible")
    whole = _clip(work, "cutsrc", 30, 5, work / "gen").read_bytes()
    (work / "visible" / "cut.mp4").write_bytes(whole[: int(len(whole) * 0.6)])  # breaks mid-way
    (work / "visible" / "notes.mp4").write_text("not a video\n")
    make_contract_model(work / "toy.onnx", input_hw=(96, 160))
    return work


@pytest.fixture(scope="module")
def local(inputs: Path) -> tuple[Path, list[str]]:
    """The reference: every input tracked without Ray; its 'amot: failed:' lines."""
    out = inputs / "out_local"
    proc = subprocess.run([sys.executable, "-c", "from amot_cli.cli import main; main()", "track",
                           inputs / "visible", inputs / "hidden", "--model", inputs / "toy.onnx", "-o", out,
                           "--threads", "1", "--quiet"], capture_output=True, text=True, timeout=600,
                          env=_env())
    assert proc.returncode == 2, proc.stderr  # notes.mp4 and cut.mp4 fail
    return out, [line for line in proc.stderr.splitlines() if line.startswith("amot: failed:")]


def _env() -> dict[str, str]:
    import os

    return {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


@pytest.fixture(scope="module")
def report(inputs: Path) -> dict:
    pytest.importorskip("ray", reason="the Ray tests need the ray extra: pip install -e '.[ray]'")
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is missing: Ray tests need a private network namespace")
    probe = subprocess.run(NAMESPACE + ["true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"unshare refused ({probe.stderr.strip()[:120]}): Ray tests need root for a private "
                    "network namespace, so that no test traffic leaves loopback")
    script = f"ip link set lo up && exec {sys.executable} {REPO / 'tests' / 'ray_scenario.py'} " \
             f"{inputs} {inputs / 'toy.onnx'}"
    proc = subprocess.run(NAMESPACE + ["bash", "-c", script], capture_output=True, text=True, timeout=1200,
                          env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((inputs / "report.json").read_text())
    shutil.rmtree(data["ray_tmp"], ignore_errors=True)  # Ray's session files; its processes are gone
    assert data["cluster"]["rc"] == 0, data["cluster"]["stderr"]
    return data


def _same(a: Path, b: Path, names: list[str]) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _summary(out: Path) -> dict[str, dict]:
    return {s["name"]: s for s in json.loads((out / "summary.json").read_text())["sequences"]}


def test_ray_batch_matches_local_run(report: dict, inputs: Path, local: tuple[Path, list[str]]) -> None:
    ref, ref_failures = local
    out = inputs / "out_batch"
    run = report["batch"]
    assert run["rc"] == 2 and "Traceback" not in run["stderr"]
    failures = [line for line in run["stderr"].splitlines() if line.startswith("amot: failed:")]
    assert sorted(failures) == sorted(ref_failures)  # broken sources reported exactly as locally
    _same(out, ref, ["a.txt", "a.mp4", "h.txt", "h.mp4", "cut.txt", "cut.mp4"])  # byte for byte
    seqs, ref_seqs = _summary(out), _summary(ref)
    for name in ("a", "h", "cut"):
        for key in ("status", "frames", "tracks", "broke_at_frame", "error"):
            assert seqs[name][key] == ref_seqs[name][key], (name, key)
    assert seqs["h"]["ray"]["shipped"] is True and seqs["a"]["ray"]["shipped"] is False
    assert seqs["a"]["outputs"] == [str(out / "a.txt"), str(out / "a.mp4")]
    runner = json.loads((out / "summary.json").read_text())["runner"]
    assert runner["name"] == "ray" and runner["nodes"] == 2 and runner["cpus"] == 2
    assert not list(out.glob(".*"))


def test_ray_worker_killed_mid_sequence_is_retried(report: dict, inputs: Path,
                                                   local: tuple[Path, list[str]]) -> None:
    run = report["kill"]
    assert run["killed_pid"] is not None, "the worker never started encoding slow"
    assert run["rc"] == 0, run["stderr"]
    out = inputs / "out_kill"
    assert _summary(out)["slow"]["ray"]["attempt"] == 2  # the killed attempt, then the retry
    _same(out, local[0], ["slow.txt", "slow.mp4"])


def test_ray_driver_sigterm_then_resume(report: dict, inputs: Path, local: tuple[Path, list[str]]) -> None:
    run = report["term"]
    assert run["seen"] >= 1 and run["rc"] == 143
    assert run["stderr"].splitlines() == [line for line in run["stderr"].splitlines()
                                          if line.startswith("amot: error: interrupted (SIGTERM)")]
    assert not [n for n in run["listing"] if n.startswith(".")]  # no partial files
    done = {s["name"] for s in run["summary"]["sequences"]}
    assert done and {f"{n}.txt" for n in done} <= set(run["listing"])
    assert run["resume"]["rc"] == 0, run["resume"]["stderr"]
    _same(inputs / "out_term", local[0], [f"b{i}.{ext}" for i in (1, 2, 3) for ext in ("txt", "mp4")])


def test_shipping_round_trip(tmp_path: Path) -> None:
    """No cluster needed: the fingerprint sees a moved or changed file; packed bytes unpack to a
    source that yields the same frames."""
    seq = write_sequences(tmp_path / "g", 1, 5, seed=7, preset="easy", size=(256, 160), video=True)[0]
    for src in (open_source(tmp_path / "g" / f"{seq.name}.mp4"), open_source(tmp_path / "g" / seq.name)):
        expected = fingerprint(src)
        assert visible_here(src, expected)
        copy = unpack_source(src, pack_source(src, 1 << 30), tmp_path / f"ship-{src.kind}")
        assert copy.name == src.name and copy.num_frames == src.num_frames
        assert not visible_here(copy, expected)  # other paths: not the driver's files
        for (n1, f1), (n2, f2) in zip(src.frames(), copy.frames()):
            assert n1 == n2 and (f1 == f2).all()
        with pytest.raises(AmotError, match="not visible to the Ray worker"):
            pack_source(src, 10)
    video = tmp_path / "g" / f"{seq.name}.mp4"
    src = open_source(video)
    expected = fingerprint(src)
    data = bytearray(video.read_bytes())
    data[-10] ^= 0xFF  # same size, different tail
    video.write_bytes(bytes(data))
    assert not visible_here(src, expected)
    blob = ModelBlob(name="m.onnx", sha256="ab" * 32, data=b"model-bytes")
    path = blob.materialize(tmp_path / "cache")
    assert path.read_bytes() == b"model-bytes" and blob.materialize(tmp_path / "cache") == path


@pytest.mark.parametrize("extra,message", [(["--workers", "2"], "--workers and --ray exclude each other"),
                                           (["udp://127.0.0.1:9"], "run them without --ray"),
                                           (["--jsonl", "-"], "run them without --ray")])
def test_ray_option_conflicts(extra: list[str], message: str, inputs: Path, capsys) -> None:
    args = ["track", inputs / "visible" / "a.mp4", "--model", inputs / "toy.onnx", "--ray", "auto",
            "-o", inputs / "never", "--quiet"]
    if extra[0].startswith("udp"):
        args.insert(2, extra[0])
    else:
        args += extra
    assert run_amot(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (inputs / "never").exists()
