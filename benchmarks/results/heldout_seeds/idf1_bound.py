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
folders: the fixed split and every held-out seed pair here (``uav*_hard*``). A second table pools
each split's scenes over all the folders (IDTP = IDF1 x (boxes output + in the ground truth) / 2,
summed), which is the IDF1 of all those scenes evaluated as one set.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_DIRS = (HERE.parent, *sorted(HERE.glob("uav*_hard*")))
ROWS = ("amot", "baseline", "baseline_nogate")


def box_counts(metrics: dict) -> tuple[float, float]:
    """(CLEAR's TP, boxes output + boxes in the ground truth) from CLEAR's counts (all classes summed)."""
    fp, fn, idsw, mota = metrics["CLR_FP"], metrics["CLR_FN"], metrics["IDSW"], metrics["MOTA"]
    gt = (fn + fp + idsw) / (1.0 - mota)
    tp = gt - fn
    return tp, 2 * tp + fp + fn


def detection_f1(metrics: dict) -> float:
    """Detection F1 of a tracker's output boxes from CLEAR's counts (all classes summed)."""
    tp, boxes = box_counts(metrics)
    return 2 * tp / boxes


def pooled(dirs: list[Path]) -> None:
    """Each split's scenes of all ``dirs`` as one set: IDF1 from the summed IDTP and box counts."""
    print("\n| split | scenes from | tracker | pooled IDF1 | IDs | pooled baseline IDF1 + 5 |")
    print("|---|---|---|---|---|---|")
    for split in ("uav", "hard", "combined"):
        sums = {row: [0.0, 0.0, 0] for row in ROWS}  # IDTP, boxes, IDSW
        labels = {}
        for folder in dirs:
            results = json.loads((folder / "ablation.json").read_text())["results"]
            for row in ROWS:
                labels[row] = results[row]["label"]
                m = results[row]["metrics"][split]["COMBINED"]
                _, boxes = box_counts(m)
                sums[row][0] += m["IDF1"] * boxes / 2
                sums[row][1] += boxes
                sums[row][2] += m["IDSW"]
        target = 200 * sums["baseline"][0] / sums["baseline"][1] + 5
        for row in ROWS:
            idtp, boxes, idsw = sums[row]
            print(f"| {split} | {len(dirs)} folders | {labels[row]} | {200 * idtp / boxes:.1f} | {idsw} | {target:.1f} |")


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
    folders = [Path(a) for a in sys.argv[1:]] or list(DEFAULT_DIRS)
    main(folders)
    pooled(folders)
