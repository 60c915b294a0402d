"""The most IDF1 a tracker's own boxes allow, from an ``ablation.json`` of ``run_all.py``:

    python benchmarks/results/heldout_seeds/idf1_bound.py [RESULTS_DIR ...] > idf1_bound.md

IDF1 = 2 IDTP / (boxes output + boxes in the ground truth), and detection F1 = 2 TP / (the same
sum). The identity matches (IoU >= 0.5, one ground-truth identity per track) of a frame are a
matching of its boxes, so IDTP <= the most matches each frame allows, which CLEAR's TP is except
where its bonus for keeping last frame's pairs picks fewer: IDF1 <= detection F1 up to that. The
JSON keeps CLEAR's FP, FN, IDSW and MOTA but not the ground-truth count, which follows from
MOTA = 1 - (FN + FP + IDSW) / GT. Prints, per split, each tracker's IDF1, its detection F1 and,
for issue 10's target, the baseline's IDF1 + 5, and the split's camera jumps (``id_switches.json``,
views that moved more than 10 px between frames; the baseline's switches follow them). Default
folders: the fixed split and every held-out seed pair here (``uav*_hard*``).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_DIRS = (HERE.parent, *sorted(HERE.glob("uav*_hard*")))
ROWS = ("amot", "baseline", "baseline_nogate")


def detection_f1(metrics: dict) -> float:
    """Detection F1 of a tracker's output boxes from CLEAR's counts (all classes summed)."""
    fp, fn, idsw, mota = metrics["CLR_FP"], metrics["CLR_FN"], metrics["IDSW"], metrics["MOTA"]
    gt = (fn + fp + idsw) / (1.0 - mota)
    tp = gt - fn
    return 2 * tp / (2 * tp + fp + fn)


def main(dirs: list[Path]) -> None:
    print("| results | split | camera jumps | tracker | IDF1 | detection F1 of its boxes | IDs | baseline IDF1 + 5 |")
    print("|---|---|---|---|---|---|---|---|")
    for folder in dirs:
        results = json.loads((folder / "ablation.json").read_text())["results"]
        jumps = json.loads((folder / "id_switches.json").read_text())["camera_jumps"]
        for split in ("uav", "hard", "combined"):
            target = 100 * results["baseline"]["metrics"][split]["COMBINED"]["IDF1"] + 5
            for row in ROWS:
                m = results[row]["metrics"][split]["COMBINED"]
                name = "fixed split" if folder == HERE.parent else folder.name
                print(f"| {name} | {split} | {jumps[split]} | {results[row]['label']} | {100 * m['IDF1']:.1f} | "
                      f"{100 * detection_f1(m):.1f} | {m['IDSW']} | {target:.1f} |")


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:]] or list(DEFAULT_DIRS))
