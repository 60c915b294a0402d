"""The real-footage fixture: OpenCV's sample clip ``vtest.avi`` and its hand-checked boxes.

The clip is not in the repository. It ships in Debian's ``opencv-doc`` package
(``examples/data/vtest.avi``, 768x576, 10 fps, 795 frames); :func:`find_vtest` looks for it
(``$AMOT_VTEST``, ``data/real/vtest.avi``, an installed ``opencv-doc``) and
:func:`fetch_vtest` gets it with ``apt-get download opencv-doc`` + ``dpkg-deb -x`` (no root
needed for the download itself). The boxes are ``tests/fixtures/real/vtest/gt/gt.txt``
(provenance and annotation rules in ``tests/fixtures/real/README.md``).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from amot_cli.io.mot_text import MotTable, read_mot

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "real" / "vtest"
PACKAGE = "opencv-doc"
MEMBER = Path("usr/share/doc/opencv-doc/examples/data/vtest.avi")
CACHE = REPO / "data" / "real" / "vtest.avi"   # data/ is git-ignored
FPS = 10.0
FRAMES = 300   # the annotated span: frames 1..300, every 10th frame annotated


def find_vtest() -> Path | None:
    """The clip if it is already on this machine."""
    for cand in (os.environ.get("AMOT_VTEST"), CACHE, Path("/") / MEMBER):
        if cand and Path(cand).is_file():
            return Path(cand)
    return None


def fetch_vtest(dest: Path = CACHE, timeout_s: float = 300.0) -> Path:
    """Download ``opencv-doc`` with apt and extract the clip to ``dest``; RuntimeError with the
    reason when apt is not available or the download fails."""
    found = find_vtest()
    if found:
        return found
    for tool in ("apt-get", "dpkg-deb"):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool} is not available: cannot fetch {PACKAGE}")
    with tempfile.TemporaryDirectory(prefix="amot-vtest-") as tmp:
        run = subprocess.run(["apt-get", "download", PACKAGE], cwd=tmp, capture_output=True,
                             text=True, timeout=timeout_s)
        debs = list(Path(tmp).glob(f"{PACKAGE}_*.deb"))
        if run.returncode != 0 or not debs:
            last = (run.stderr.strip().splitlines() or ["no .deb written"])[-1]
            raise RuntimeError(f"apt-get download {PACKAGE} failed: {last}")
        subprocess.run(["dpkg-deb", "-x", str(debs[0]), str(Path(tmp) / "x")], check=True,
                       capture_output=True, timeout=timeout_s)
        dest.parent.mkdir(parents=True, exist_ok=True)
        part = dest.with_name(f".{dest.name}.part")
        shutil.copyfile(Path(tmp) / "x" / MEMBER, part)
        os.replace(part, dest)
    return dest


def load_fixture() -> MotTable:
    """The hand-checked ground truth (MOT17 layout: conf 0 = mostly hidden, not scored)."""
    return read_mot(FIXTURE / "gt" / "gt.txt")


def annotated_frames(gt: MotTable) -> list[int]:
    return sorted(int(f) for f in set(gt.frames.tolist()))
