"""Run ``amot track --ray`` against a real two-node Ray cluster on loopback; write a JSON report.

Used by ``test_ray_runner.py``; run inside a private network and PID namespace::

    unshare -n -p -f --mount-proc bash -c 'ip link set lo up; exec python ray_scenario.py WORK MODEL'

(Ray binds to the machine's network interface even when told 127.0.0.1; in a namespace whose
only interface is loopback it reports node IP 127.0.0.1 and no packet leaves the machine.
Leaving the PID namespace ends every Ray process started here.) The two nodes run in a
further mount namespace with an empty tmpfs over ``WORK/hidden``, so the sources there are
invisible to the workers and must be shipped by the driver. ``WORK/visible`` is seen by all.

Phases: ``batch`` (visible, broken and hidden sources), ``kill`` (the worker process tracking
``slow`` is SIGKILLed mid-sequence), ``term`` (the driver gets SIGTERM after the first of three
sequences, then ``--resume``). Nothing here asserts; the test reads ``WORK/report.json``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PORT = 6391
ADDRESS = f"127.0.0.1:{PORT}"


def amot(*args: object) -> list[str]:
    return [sys.executable, "-c", "from amot_cli.cli import main; main()", *map(str, args)]


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str, str]:
    """Wait for ``proc``; past ``timeout`` kill it and return rc None, with what it had written, so
    one stuck phase fails its own test with its stderr (not the whole scenario with a traceback)."""
    try:
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return None, out, f"(killed: still running after {timeout:.0f} s)\n{err}"


def run(cmd: list[str], timeout: float = 240) -> dict:
    rc, out, err = finish(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                          timeout)
    return {"rc": rc, "stdout": out, "stderr": err}


KILL_DELAY_S = 2.0   # between the partial video appearing and the SIGKILL


def wait_until(predicate, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        found = predicate()
        if found:
            return found
        time.sleep(0.05)
    return False


def start_cluster(work: Path, env: dict[str, str], ray_tmp: Path) -> dict:
    """Head + one more node, 1 CPU each; ``ray_tmp`` short: Ray's socket paths must fit 107 bytes."""
    ray = [sys.executable, "-m", "ray.scripts.scripts", "start", "--node-ip-address", "127.0.0.1",
           "--num-cpus", "1", "--disable-usage-stats", "--temp-dir", str(ray_tmp),
           "--object-store-memory", str(100 * 1024 * 1024)]
    head = " ".join(ray + ["--head", "--port", str(PORT), "--include-dashboard=false"])
    node = " ".join(ray + ["--address", ADDRESS])
    script = f"mount -t tmpfs tmpfs {work / 'hidden'} && {head} && {node}"
    p = subprocess.run(["unshare", "-m", "bash", "-c", script], env=env, capture_output=True, text=True,
                       timeout=180)
    return {"rc": p.returncode, "stderr": p.stderr[-3000:]}


def main() -> None:
    work, model = Path(sys.argv[1]), Path(sys.argv[2])
    vis, hidden = work / "visible", work / "hidden"
    node_tmp = work / "node-tmp"
    node_tmp.mkdir(exist_ok=True)
    env = {**os.environ, "TMPDIR": str(node_tmp), "RAY_USAGE_STATS_ENABLED": "0"}
    ray_tmp = Path(tempfile.mkdtemp(prefix="amot-rt-", dir="/tmp"))  # removed by the test
    report: dict = {"ray_tmp": str(ray_tmp), "cluster": start_cluster(work, env, ray_tmp)}
    common = ["--model", model, "--ray", ADDRESS, "--threads", "1", "--quiet"]
    if report["cluster"]["rc"] == 0:
        report["batch"] = run(amot("track", vis / "a.mp4", vis / "notes.mp4", vis / "cut.mp4", hidden / "h.mp4",
                                   "-o", work / "out_batch", *common))
        report["kill"] = kill_phase(work, vis, node_tmp, common)
        report["term"] = term_phase(work, vis, common)
    (work / "report.json").write_text(json.dumps(report, indent=1))


def kill_phase(work: Path, vis: Path, node_tmp: Path, common: list) -> dict:
    """SIGKILL the worker process while it encodes ``slow`` (its partial video exists)."""
    proc = subprocess.Popen(amot("track", vis / "slow.mp4", "-o", work / "out_kill", *common),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    scratch = node_tmp / "amot-ray"
    partial = wait_until(lambda: next(iter(scratch.glob("*-slow-*/out/.slow.partial.mp4")), None)
                         if scratch.is_dir() else None, 60)
    killed = None
    if partial:
        # The attempt announces itself to the progress actor without waiting (a task blocked in
        # ray.get lends its CPU away); on a loaded machine that message can still be in flight
        # when the partial video appears, and a SIGKILL then loses it. Give it time to land.
        time.sleep(KILL_DELAY_S)
        if partial.is_file():    # still encoding: kill it mid-sequence
            killed = int(partial.parent.parent.name.split("-", 1)[0])  # <pid>-slow-XXXX
            os.kill(killed, signal.SIGKILL)
    rc, out, err = finish(proc, 300)
    return {"rc": rc, "stdout": out, "stderr": err, "killed_pid": killed}


def term_phase(work: Path, vis: Path, common: list) -> dict:
    """SIGTERM the driver once the first of three sequences is in summary.json, then resume."""
    out = work / "out_term"
    args = ["track", vis / "b1.mp4", vis / "b2.mp4", vis / "b3.mp4", "-o", out, *common]
    proc = subprocess.Popen(amot(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def finished() -> int:
        try:
            return len(json.loads((out / "summary.json").read_text())["sequences"])
        except (OSError, ValueError, KeyError):
            return 0

    seen = wait_until(finished, 60)
    proc.send_signal(signal.SIGTERM)
    rc, stdout, stderr = finish(proc, 120)
    listing = sorted(p.name for p in out.iterdir())
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else None
    resumed = run(amot(*args, "--resume"))
    return {"rc": rc, "stdout": stdout, "stderr": stderr, "seen": seen, "listing": listing,
            "summary": summary, "resume": resumed}


if __name__ == "__main__":
    main()
