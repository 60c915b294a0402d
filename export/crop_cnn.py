"""A pixel-level reference for the vehicle-class decision: a small CNN trained only on the
vehicles' crops of the network input.

    python -m export.crop_cnn --model models/amot-synth-s.onnx --minutes 35 --batch 64 \
        --test hard:3000:10:40 --test hard:12000:10:40 --test uav:11000:3:80 --test uav:12000:3:80 \
        --out benchmarks/results/class_probe/crop_cnn [--save runs/crop_cnn.pt]

``export.class_probe`` showed that no linear probe on a JDE model's trunk decides car / van /
truck / bus better than its ``hm`` head. This asks the next question: how well can anything
decide it from the same pixels? Each sample of ``class_probe.vehicle_samples`` becomes a
``CROP_PX`` x ``CROP_PX`` window of the letterboxed network input (the runtime's letterbox,
JPEG round trip included) centred on its centre cell, and a classifier that sees nothing
else (no heatmap, no boxes, no neighbours beyond the window) learns the class. Training
scenes stream from fresh random seeds (``uav`` / ``hard`` / ``easy`` in the training mix 45 /
45 / 10), disjoint from the ``--test`` seeds; cars are kept with probability ``CAR_KEEP`` so that
the classes are about as common as in JDE training (``--vehicle-share van=0.28,truck=0.17,bus=0.25``).
It stops after ``--minutes``. The scores are ``class_probe.scores`` on the ``--test`` sets,
beside the model's own head decision on the same samples.

If such a classifier reaches the targets' level (van recall well above the head's), the
pixels carry the class and a JDE trunk could learn it; if it stays near the head, the
renderer's cars and vans are that alike at this input scale.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from torch.utils.data import DataLoader, IterableDataset

from amot_cli.detect.onnx_model import OnnxDetector
from export.class_probe import (VEHICLE_NAMES, cells_3x3, head_decision, parse_set, scores, vehicle_samples,
                                write_outputs)

CROP_PX = 48           # crop side in network-input px (12 stride-4 cells)
CAR_KEEP = 0.35        # share of car samples kept for training
TRAIN_MIX = (("uav", 0.45), ("hard", 0.45), ("easy", 0.10))
TRAIN_SEED_BASE = 900_000   # training scenes: seeds from here on, one per scene


def crops(tensor: NDArray[np.float32], samples: NDArray[np.float64]) -> NDArray[np.float32]:
    """(M, 3, CROP_PX, CROP_PX) windows of ``tensor`` (1, 3, H, W) centred on each sample's
    centre cell (columns 1, 2 of ``samples``, stride 4); outside the input reads 0.5."""
    r = CROP_PX // 2
    padded = np.pad(tensor[0], ((0, 0), (r, r), (r, r)), constant_values=0.5)
    out = np.empty((len(samples), 3, CROP_PX, CROP_PX), np.float32)
    for i, (cx, cy) in enumerate(samples[:, 1:3].astype(int)):
        x, y = cx * 4 + 2, cy * 4 + 2           # the cell's centre in input px, + r in padded px
        out[i] = padded[:, y:y + CROP_PX, x:x + CROP_PX]
    return out


class _TrainingCrops(IterableDataset):
    """Endless (crop, label) pairs from fresh scenes (10 frames each), cars subsampled."""

    def __init__(self, model_path: Path, seed: int) -> None:
        self.model_path, self.seed = model_path, seed

    def __iter__(self):
        det = OnnxDetector(self.model_path, threads=1)
        rng = np.random.default_rng(self.seed)
        names, weights = zip(*TRAIN_MIX)
        scene = 0
        while True:
            preset = names[int(rng.choice(len(names), p=weights))]
            for _, tensor, samples in vehicle_samples(det, [(preset, TRAIN_SEED_BASE + self.seed * 100_000 + scene, 1, 10)]):
                keep = (samples[:, 0] != VEHICLE_NAMES.index("car")) | (rng.random(len(samples)) < CAR_KEEP)
                for crop, label in zip(crops(tensor, samples[keep]), samples[keep, 0].astype(np.int64)):
                    if rng.random() < 0.5:   # the vehicles drive both ways: a flip keeps the class
                        crop = crop[:, :, ::-1].copy()
                    yield torch.from_numpy(crop), int(label)
            scene += 1


def build_cnn(classes: int = len(VEHICLE_NAMES)) -> nn.Sequential:
    """A plain VGG-style classifier for CROP_PX crops (about 0.4 M parameters)."""
    layers: list[nn.Module] = []
    for cin, cout, stride in ((3, 32, 1), (32, 48, 2), (48, 64, 1), (64, 96, 2), (96, 128, 1), (128, 160, 2)):
        layers += [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(160, classes))


def train(model_path: Path, minutes: float, batch: int, lr: float, seed: int, log=print) -> nn.Module:
    torch.manual_seed(seed)
    cnn = build_cnn()
    opt = torch.optim.AdamW(cnn.parameters(), lr=lr, weight_decay=1e-4)
    loader = DataLoader(_TrainingCrops(model_path, seed), batch_size=batch, num_workers=1)
    start, step, seen = time.monotonic(), 0, 0
    cnn.train()
    for x, y in loader:
        progress = (time.monotonic() - start) / (minutes * 60)
        if progress >= 1.0:
            break
        for group in opt.param_groups:   # cosine over the time budget
            group["lr"] = lr * 0.5 * (1 + np.cos(np.pi * progress))
        loss = nn.functional.cross_entropy(cnn(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step, seen = step + 1, seen + len(y)
        if step % 50 == 0:
            log(f"step {step}, {seen} crops, {time.monotonic() - start:.0f} s, loss {loss.item():.3f}")
    log(f"stopped at step {step} ({seen} crops)")
    return cnn.eval()


def head_shares(head_scores: NDArray[np.float32], model_classes: list[str]) -> NDArray[np.float32]:
    """(N, 4) each vehicle class's highest ``hm`` score over the 3x3 cells, divided by their sum:
    the head's decision as a distribution over ``VEHICLE_NAMES``, to combine with the CNN's.
    head_scores (N, 9 * K) post-sigmoid scores, laid out as ``Samples.head_logits``."""
    k = len(model_classes)
    per_class = head_scores.reshape(-1, 9, k).max(axis=1)[:, [model_classes.index(n) for n in VEHICLE_NAMES]]
    per_class = np.maximum(per_class, 1e-6)
    return per_class / per_class.sum(axis=1, keepdims=True)


def evaluate(cnn: nn.Module, model_path: Path, test_sets, threads: int) -> dict:
    """Per test set: the CNN's scores, the ONNX model's own head decision on the same samples,
    and the two combined (the CNN's log-probabilities plus the log of ``head_shares``): if the
    combination beats both, the crop carries what the trunk does not use."""
    det = OnnxDetector(model_path, threads=threads)
    classes = list(det.meta.classes)
    out: dict = {}
    for s, name in enumerate(":".join(map(str, t)) for t in test_sets):
        rows, cnn_logp, head_logits = [], [], []
        for _, tensor, samples in vehicle_samples(det, [test_sets[s]]):
            if not len(samples):
                continue
            with torch.no_grad():
                cnn_logp.append(torch.log_softmax(cnn(torch.from_numpy(crops(tensor, samples))), 1).numpy())
            hm = det.run(tensor)["hm"][0]     # scores: they order as the logits do
            head_logits += list(cells_3x3(hm, samples[:, 1:3].astype(np.int64)).reshape(len(samples), -1))
            rows.append(samples)
        if not rows:
            raise SystemExit(f"{name}: no evaluated vehicles in these scenes")
        table = np.concatenate(rows)
        y, sizes = table[:, 0].astype(np.int64), table[:, 3].astype(np.float32)
        head_scores = np.asarray(head_logits, np.float32)
        logp = np.concatenate(cnn_logp)
        out[name] = {"head": scores(head_decision(head_scores, classes), y, sizes),
                     "crop cnn": scores(logp.argmax(1), y, sizes),
                     "head + crop cnn": scores((logp + np.log(head_shares(head_scores, classes))).argmax(1), y, sizes)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True, help="contract ONNX: its letterbox, and its head to compare")
    ap.add_argument("--test", action="append", required=True, help="preset:seed:num_seqs:frames")
    ap.add_argument("--minutes", type=float, default=20.0, help="training time")
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write OUT.json and OUT.md")
    ap.add_argument("--save", type=Path, default=None, help="also save the trained CNN's state_dict here (e.g. under runs/)")
    args = ap.parse_args(argv)
    if not args.model.is_file():
        raise SystemExit(f"{args.model}: no such file")
    torch.set_num_threads(args.threads)
    test_sets = [parse_set(s) for s in args.test]
    cnn = train(args.model, args.minutes, args.batch, args.lr, args.seed, log=lambda m: print(m, flush=True))
    if args.save is not None:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        torch.save(cnn.state_dict(), args.save)
    result = {"model": str(args.model), "crop_px": CROP_PX, "minutes": args.minutes, "seed": args.seed,
              "parameters": sum(p.numel() for p in cnn.parameters()), "test": evaluate(cnn, args.model, test_sets, args.threads)}
    lines = [f"# Vehicle class from the crop alone ({CROP_PX} px, {result['parameters']} parameters, "
             f"{args.minutes:g} min) against `{args.model}`'s head", "",
             "| scenes | decided by | samples | car | van | truck | bus | balanced |", "|---|---|---|---|---|---|---|---|"]
    for name, ways in result["test"].items():
        for way, sc in ways.items():
            r = sc["recall"]
            lines.append(f"| {name} | {way} | {sc['samples']} | " + " | ".join(f"{r[n]:.3f}" if n in r else "-" for n in VEHICLE_NAMES)
                         + f" | {sc['balanced_accuracy']:.3f} |")
    write_outputs(args.out, result, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
