"""One table of AP50 per class over many seed sets: ``benchmarks/detection_ap.py``'s JSON files in a
folder (one model each), with how many sets meet issue 10's targets and the median per class.

    python benchmarks/results/render_v7/seed_table.py FOLDER [FOLDER_B] > README.md

With a second folder (the same seeds on another renderer or model), each cell reads A / B.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

CLASSES = ("pedestrian", "car", "van", "truck", "bus")
TARGET = {"pedestrian": 0.95, "car": 0.90, "van": 0.90, "truck": 0.90, "bus": 0.90}


def load(folder: Path) -> dict[int, dict]:
    """seed -> the first model's result of each ``*.json`` in ``folder``."""
    out = {}
    for p in sorted(folder.glob("*.json")):
        d = json.loads(p.read_text())
        out[int(d["seed"])] = {**d["results"][0], "sets": f"{d['num_seqs']} x {d['frames_per_seq']}",
                               "distinct": d.get("distinct_objects", {})}
    return out


def main(folders: list[Path]) -> None:
    runs = [load(f) for f in folders]
    seeds = sorted(set(runs[0]).intersection(*runs[1:]))
    first = runs[0][seeds[0]]
    print(f"AP50 per class, `{first['model']}`, {len(seeds)} `hard` seed sets of {first['sets']} frames"
          + (f"; cells: {' / '.join(str(f) for f in folders)}" if len(runs) > 1 else "") + ".\n")
    print("| seed | " + " | ".join(CLASSES) + " | distinct pedestrians |")
    print("|---" * (len(CLASSES) + 2) + "|")
    for s in seeds:
        cells = [" / ".join(f"{r[s]['ap50'].get(c, float('nan')):.3f}" for r in runs) for c in CLASSES]
        ped = " / ".join(str(r[s]["distinct"].get("pedestrian", "")) for r in runs)
        print(f"| {s} | " + " | ".join(cells) + f" | {ped} |")
    meets = [" / ".join(f"{sum(r[s]['ap50'].get(c, 0) >= TARGET[c] for s in seeds)}" for r in runs) for c in CLASSES]
    print(f"| sets meeting the target (of {len(seeds)}) | " + " | ".join(meets) + " | |")
    med = [" / ".join(f"{np.median([r[s]['ap50'].get(c, np.nan) for s in seeds]):.3f}" for r in runs) for c in CLASSES]
    print("| median | " + " | ".join(med) + " | |")
    low = [" / ".join(f"{min(r[s]['ap50'].get(c, np.nan) for s in seeds):.3f}" for r in runs) for c in CLASSES]
    print("| lowest | " + " | ".join(low) + " | |")


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:]])
