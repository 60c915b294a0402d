"""Where a JDE model's vehicle-class confusion sits: in its features or in its ``hm`` head.

    python -m export.class_probe --model models/amot-synth-s.onnx \
        --fit hard:7000:100:10 --fit uav:7100:50:10 --test hard:3000:10:40 --test uav:11000:3:80 \
        --out benchmarks/results/class_probe/probe_stage11_150scenes

Each evaluated vehicle of a scene (at least the preset's ``min_visibility`` visible, outside the
ignored regions, its centre cell at least one cell inside the stride-4 map) is one sample. Its class is decided four ways,
always among the vehicle classes only (car, van, truck, bus; pedestrians are left out):

- ``head``: the class whose ``hm`` logit is highest anywhere in the 3x3 cells around the
  object's centre cell (stride 4, the cell the training target peaks at): the model's own
  decision, up to the peak search and the threshold.
- ``probe head 3x3``: a linear classifier on those 3x3 cells' ``hm`` logits (5 classes x 9
  cells): the most a recalibration of the head's own outputs can recover.
- ``probe trunk 1x1`` / ``probe trunk 3x3``: a linear classifier on the trunk features (the
  heads' input, C channels at stride 4) of the centre cell / its 3x3 cells.

The probes are multinomial logistic regressions (standardised inputs, L2 ``--l2``; torch's
L-BFGS, full batch) fitted on the ``--fit`` scenes and scored on the ``--test`` scenes: seeds
disjoint from each other and from every set the probe is compared on. If a linear probe on the
trunk beats the head by far, the features carry the class and the head's training does not use
it; if it does not, the confusion is already in the features. Class priors are the scenes'
own for every row alike, so the rows compare directly; the balanced accuracy (the mean of the
per-class recalls) is given beside the plain one.

Only ``JDESmall`` architectures (``export.jde_small``) with a folded contract ONNX export load
here (``load_folded_onnx``); anything else gets a one-line error. Torch-only, so it lives
under ``export/``. The frames are those of ``benchmarks/detection_ap.py`` (JPEG round trip
included).
"""
from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from amot_cli.detect.model_meta import VISDRONE_NAME
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.io.mot_text import atomic_write_text

VEHICLE_NAMES = ("car", "van", "truck", "bus")
WAYS = ("head", "probe head 3x3", "probe trunk 1x1", "probe trunk 3x3")
SIZE_EDGES_PX = (16.0, 24.0, 32.0)   # recall by size: sqrt(w h) in network-input px


@dataclass
class Samples:
    """N vehicles: labels (N,) index into ``VEHICLE_NAMES``; head_logits (N, 9 * K) the ``hm``
    logits of the 3x3 cells around each centre (K model classes, cell-major); trunk (N, 9, C)
    the trunk features of those cells, the centre cell at index 4; sets (N,) the scene set;
    sizes_px (N,) sqrt(w h) of each box in network-input px."""

    labels: NDArray[np.int64]
    head_logits: NDArray[np.float32]
    trunk: NDArray[np.float32]
    sets: NDArray[np.int64]
    sizes_px: NDArray[np.float32]


def parse_set(text: str) -> tuple[str, int, int, int]:
    """``preset:seed:num_seqs:frames`` -> its parts."""
    try:
        preset, seed, num_seqs, frames = text.split(":")
        return preset, int(seed), int(num_seqs), int(frames)
    except ValueError:
        raise SystemExit(f"{text!r}: give a scene set as preset:seed:num_seqs:frames, e.g. hard:7000:10:40") from None


def load_model(path: Path) -> torch.nn.Module:
    """The ``JDESmall`` architecture whose folded ONNX ``path`` is, with its weights."""
    import onnx

    from export.jde_small import ARCHS, DEFAULT_CLASSES, build, load_folded_onnx

    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    named = re.search(r"\barch ([\w-]+)", props.get("amot.source", ""))
    arch = named.group(1) if named and named.group(1) in ARCHS else None
    if arch is None:
        raise SystemExit(f"{path}: amot.source names no JDESmall architecture (e.g. 'arch jde-small-hcf'): "
                         "only folded JDESmall exports can be probed")
    model = build(arch, len(json.loads(props.get("amot.classes", "[]")) or DEFAULT_CLASSES))
    try:
        load_folded_onnx(model, str(path))
    except (ValueError, KeyError) as e:
        raise SystemExit(f"{path}: does not load as {arch} (give its fp32 export, not the int8 one; {e})") from None
    return model.eval()


def vehicle_samples(det: OnnxDetector, sets: list[tuple[str, int, int, int]]):
    """Per frame of ``sets``: (set index, the network input (1, 3, H, W), its samples (M, 4)
    float: label index into ``VEHICLE_NAMES``, centre cell x, y (stride 4), size sqrt(w h) in
    network-input px). The samples are the evaluated vehicles (the module docstring) whose
    centre cell has all 8 neighbours on the map; ``det`` gives the runtime's letterbox."""
    from benchmarks.detection_ap import evaluated, load_frames

    vehicle_of_class = {VISDRONE_NAME[c]: c for c in det.meta.category_ids}
    wanted = {vehicle_of_class[n]: i for i, n in enumerate(VEHICLE_NAMES) if n in vehicle_of_class}
    hh, ww = det.input_hw[0] // 4, det.input_hw[1] // 4
    for s, (preset, seed, num_seqs, frames) in enumerate(sets):
        for image, f, min_vis, _ in load_frames(preset, seed, num_seqs, frames):
            tensor, lb = det.preprocess(image)
            _, g, gt_xyxy = evaluated(np.zeros((0, 4)), f)
            keep = (f.visibility[g] >= min_vis) & np.isin(f.classes[g], list(wanted))
            centres = (gt_xyxy[:, :2] + gt_xyxy[:, 2:]) / 2.0 * lb.ratio + (lb.pad_x, lb.pad_y)
            cells = np.floor(centres / 4.0)
            keep &= (cells[:, 0] >= 1) & (cells[:, 0] < ww - 1) & (cells[:, 1] >= 1) & (cells[:, 1] < hh - 1)
            sizes = np.sqrt(np.prod(gt_xyxy[:, 2:] - gt_xyxy[:, :2], axis=1)) * lb.ratio
            labels = [wanted.get(int(c), -1) for c in f.classes[g]]
            yield s, tensor, np.c_[labels, cells, sizes][keep]


def cells_3x3(map_chw: NDArray[np.float32], cells_xy: NDArray[np.int64]) -> NDArray[np.float32]:
    """(M, 9, C) the values of the 3x3 cells around each of ``cells_xy`` (M, 2) x, y cells (each
    at least one cell inside ``map_chw`` (C, H, W)); cell-major, row by row, the centre at 4."""
    d = np.arange(-1, 2)
    ys = cells_xy[:, 1, None, None] + d[None, :, None]
    xs = cells_xy[:, 0, None, None] + d[None, None, :]
    return map_chw[:, ys, xs].reshape(map_chw.shape[0], len(cells_xy), 9).transpose(1, 2, 0)


def collect(model: torch.nn.Module, det: OnnxDetector, sets: list[tuple[str, int, int, int]], threads: int) -> Samples:
    """Every evaluated vehicle of ``sets`` as one sample (see the module docstring); ``det``
    (the same file) gives only the runtime's letterbox."""
    store: dict = {}
    hook = model.trunk.register_forward_hook(lambda _m, _i, out: store.__setitem__("trunk", out))
    rows, head, trunk, set_ids = [], [], [], []
    torch.set_num_threads(threads)
    for s, tensor, samples in vehicle_samples(det, sets):
        with torch.no_grad():
            hm = model(torch.from_numpy(tensor))["hm"][0].numpy()      # (K, H/4, W/4)
        feat = store["trunk"][0].numpy()                               # (C, H/4, W/4)
        cells = samples[:, 1:3].astype(np.int64)
        head += list(cells_3x3(hm, cells).reshape(len(samples), -1))
        trunk += list(cells_3x3(feat, cells))
        rows += list(samples)
        set_ids += [s] * len(samples)
    hook.remove()
    if not rows:
        raise SystemExit("no evaluated vehicles in the scenes given")
    table = np.asarray(rows)
    return Samples(table[:, 0].astype(np.int64), np.asarray(head, np.float32), np.asarray(trunk, np.float32),
                   np.asarray(set_ids), table[:, 3].astype(np.float32))


def head_decision(head_logits: NDArray[np.float32], model_classes: list[str]) -> NDArray[np.int64]:
    """(N,) the vehicle class with the highest ``hm`` logit over the 3x3 cells; head_logits
    (N, 9 * K) as ``Samples.head_logits`` (scores order alike)."""
    k = len(model_classes)
    per_class = head_logits.reshape(-1, 9, k).max(axis=1)
    cols = [model_classes.index(n) for n in VEHICLE_NAMES]
    return per_class[:, cols].argmax(axis=1)


def fit_probe(x: NDArray[np.float32], y: NDArray[np.int64], l2: float, classes: int = len(VEHICLE_NAMES),
              iters: int = 300):
    """A multinomial logistic regression on standardised ``x`` (N, F): returns predict(x') -> (N',)."""
    mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
    xt = torch.from_numpy((x - mean) / std).double()
    yt = torch.from_numpy(y)
    w = torch.zeros(x.shape[1], classes, dtype=torch.float64, requires_grad=True)
    b = torch.zeros(classes, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xt @ w + b, yt) + l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    w_np, b_np = w.detach().numpy(), b.detach().numpy()
    return lambda x_new: (((x_new - mean) / std) @ w_np + b_np).argmax(axis=1)


def size_labels() -> list[str]:
    e = SIZE_EDGES_PX
    return [f"< {e[0]:g} px"] + [f"{a:g}-{b:g} px" for a, b in zip(e, e[1:])] + [f">= {e[-1]:g} px"]


def scores(pred: NDArray[np.int64], y: NDArray[np.int64], sizes_px: NDArray[np.float32]) -> dict:
    """Accuracy, balanced accuracy, per-class recall, the confusion counts (true -> predicted)
    and per class the (samples, recall) in each size bin (``SIZE_EDGES_PX``; empty bins left out)."""
    recall = {n: round(float((pred[y == i] == i).mean()), 4) for i, n in enumerate(VEHICLE_NAMES) if (y == i).any()}
    confusion = {n: {m: int(((y == i) & (pred == j)).sum()) for j, m in enumerate(VEHICLE_NAMES)}
                 for i, n in enumerate(VEHICLE_NAMES) if (y == i).any()}
    bins = np.digitize(sizes_px, SIZE_EDGES_PX)
    by_size = {n: {label: [int(m.sum()), round(float((pred[m] == i).mean()), 4)]
                   for b, label in enumerate(size_labels()) if (m := (y == i) & (bins == b)).any()}
               for i, n in enumerate(VEHICLE_NAMES) if (y == i).any()}
    return {"samples": int(len(y)), "accuracy": round(float((pred == y).mean()), 4),
            "balanced_accuracy": round(float(np.mean(list(recall.values()))), 4), "recall": recall,
            "confusion": confusion, "recall_by_size": by_size}


def probe(model_path: Path, fit_sets, test_sets, l2: float, threads: int) -> dict:
    model, det = load_model(model_path), OnnxDetector(model_path, threads=threads)
    classes = list(det.meta.classes)
    fit, test = collect(model, det, fit_sets, threads), collect(model, det, test_sets, threads)
    inputs = {"probe head 3x3": lambda s: s.head_logits,
              "probe trunk 1x1": lambda s: s.trunk[:, 4],
              "probe trunk 3x3": lambda s: s.trunk.reshape(len(s.labels), -1)}
    predicted = {"head": (head_decision(fit.head_logits, classes), head_decision(test.head_logits, classes))}
    for way, features in inputs.items():
        predict = fit_probe(features(fit), fit.labels, l2)
        predicted[way] = (predict(features(fit)), predict(features(test)))
    out = {"model": str(model_path), "fit_sets": [":".join(map(str, s)) for s in fit_sets], "l2": l2,
           "trunk_channels": int(fit.trunk.shape[2]), "fit": {}, "test": {}}
    for way in WAYS:
        out["fit"][way] = scores(predicted[way][0], fit.labels, fit.sizes_px)
        for s, name in enumerate(":".join(map(str, t)) for t in test_sets):
            m = test.sets == s
            out["test"].setdefault(name, {})[way] = scores(predicted[way][1][m], test.labels[m], test.sizes_px[m])
    return out


def markdown(result: dict) -> str:
    lines = [f"# Vehicle class: head against linear probes (`{result['model']}`)", "",
             f"Probes fitted on {', '.join(result['fit_sets'])} (L2 {result['l2']:g}; trunk "
             f"{result['trunk_channels']} channels). Recall per class, accuracy, balanced accuracy; "
             "car -> van = cars called van, van -> car = vans called car.", "",
             "| scenes | decided by | samples | car | van | truck | bus | accuracy | balanced | car -> van | van -> car |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = [("fit: " + "+".join(result["fit_sets"]), result["fit"])] + [(k, v) for k, v in result["test"].items()]
    for name, ways in rows:
        for way, s in ways.items():
            r, c = s["recall"], s["confusion"]
            lines.append(f"| {name} | {way} | {s['samples']} | " + " | ".join(f"{r[n]:.3f}" if n in r else "-" for n in VEHICLE_NAMES)
                         + f" | {s['accuracy']:.3f} | {s['balanced_accuracy']:.3f} | {c.get('car', {}).get('van', 0)}"
                         f" | {c.get('van', {}).get('car', 0)} |")
    lines += ["", "Recall by size (sqrt(w h) in network-input px; samples in brackets), held-out scenes:", "",
              "| scenes | decided by | class | " + " | ".join(size_labels()) + " |",
              "|---|---|---|" + "---|" * len(size_labels())]
    for name, ways in result["test"].items():
        for way in ("head", "probe trunk 3x3"):
            for cls in ("car", "van"):
                cells = ways[way]["recall_by_size"].get(cls, {})
                lines.append(f"| {name} | {way} | {cls} | " + " | ".join(
                    f"{cells[b][1]:.3f} ({cells[b][0]})" if b in cells else "-" for b in size_labels()) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path | None, result: dict, text: str) -> None:
    """Print ``text``; with ``out``, also write OUT.json (``result``) and OUT.md (``text``), each
    to a temporary name first."""
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out.with_suffix(".json"), json.dumps(result, indent=1) + "\n")
        atomic_write_text(out.with_suffix(".md"), text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True, help="a folded JDESmall contract ONNX (fp32)")
    ap.add_argument("--fit", action="append", required=True, help="preset:seed:num_seqs:frames the probes learn on")
    ap.add_argument("--test", action="append", required=True, help="preset:seed:num_seqs:frames they are scored on")
    ap.add_argument("--l2", type=float, default=1e-3, help="L2 penalty on the probe weights (standardised inputs)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write OUT.json and OUT.md")
    args = ap.parse_args(argv)
    if not args.model.is_file():
        raise SystemExit(f"{args.model}: no such file")
    result = probe(args.model, [parse_set(s) for s in args.fit], [parse_set(s) for s in args.test], args.l2, args.threads)
    write_outputs(args.out, result, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
