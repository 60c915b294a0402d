"""Train the default JDE model on ``amot synth`` scenes drawn on the fly.

    python -m export.train --out ckpt/synth-s --steps 4000 --batch 8 --time-limit-min 110

Checkpoints (``last.pt``, every ``--ckpt-every`` steps) hold the model, the loss module
(classifier + task uncertainties), the optimiser and the step, so ``--resume`` continues a
run. Samples come from a background worker process so rendering overlaps the training step.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from amot_cli.sizes import parse_wh
from export.data import SynthStream
from export.jde_small import DEFAULT_CLASSES, JDESmall, count_parameters
from export.losses import JDELoss


class _Batches(IterableDataset):
    def __init__(self, seed: int, batch: int, input_hw, crop_hw, num_ids: int) -> None:
        self.seed, self.batch, self.input_hw, self.crop_hw, self.num_ids = seed, batch, input_hw, crop_hw, num_ids

    def __iter__(self):
        info = get_worker_info()
        wid = info.id if info else 0
        stream = SynthStream(self.seed * 1000 + wid, DEFAULT_CLASSES, self.input_hw, self.crop_hw,
                             num_ids=self.num_ids)
        while True:
            b = stream.batch(self.batch)
            yield {k: torch.from_numpy(v) for k, v in vars(b).items()}


def _hw(text: str) -> tuple[int, int]:
    """'672x384' (WIDTHxHEIGHT, amot's one size convention) -> (H, W)."""
    w, h = parse_wh(text, "size", multiple_of=32)
    return h, w


def lr_at(step: int, total: int, base: float, warmup: int = 200, time_fraction: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to 1 % over the run; the run's progress is the larger of
    the step fraction and the fraction of the time limit used, so a time-limited run still ends
    at the low learning rate."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = max((step - warmup) / max(1, total - warmup), time_fraction)
    return 1e-2 * base + (base - 1e-2 * base) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--input", type=_hw, default=(384, 672), help="letterbox size WIDTHxHEIGHT (672x384)")
    ap.add_argument("--crop", type=_hw, default=(256, 448), help="training crop WIDTHxHEIGHT (448x256)")
    ap.add_argument("--num-ids", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--ckpt-every", type=int, default=200)
    ap.add_argument("--log-every", type=int, default=20)
    ap.add_argument("--time-limit-min", type=float, default=0.0, help="stop (and save) after this long")
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args(argv)

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    model = JDESmall(len(DEFAULT_CLASSES))
    crit = JDELoss(128, args.num_ids)
    opt = torch.optim.AdamW(list(model.parameters()) + list(crit.parameters()), lr=args.lr, weight_decay=1e-4)
    step, elapsed_before = 0, 0.0
    last = args.out / "last.pt"
    if args.resume and last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        crit.load_state_dict(ck["loss"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        elapsed_before = float(ck.get("elapsed_s", 0.0))
    print(f"params {count_parameters(model)}; start step {step}", flush=True)
    loader = DataLoader(_Batches(args.seed + step, args.batch, args.input, args.crop, args.num_ids),
                        batch_size=None, num_workers=args.workers, prefetch_factor=2 if args.workers else None,
                        persistent_workers=bool(args.workers))
    t0 = time.time() - elapsed_before  # time limits count the whole run, resumes included
    limit_s = args.time_limit_min * 60
    log = open(args.out / "train.log", "a")

    def save() -> None:
        tmp = args.out / "last.pt.tmp"
        torch.save({"model": model.state_dict(), "loss": crit.state_dict(), "optimizer": opt.state_dict(),
                    "step": step, "elapsed_s": time.time() - t0, "args": {k: str(v) for k, v in vars(args).items()},
                    "classes": list(DEFAULT_CLASSES)}, tmp)
        os.replace(tmp, last)

    model.train()
    running: dict[str, float] = {}
    for batch in loader:
        if step >= args.steps:
            break
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args.steps, args.lr,
                            time_fraction=(time.time() - t0) / limit_s if limit_s else 0.0)
        out = model(batch["images"])
        loss, parts = crit(out, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        step += 1
        for k, v in parts.items():
            running[k] = running.get(k, 0.0) + v
        if step % args.log_every == 0:
            rec = {k: round(v / args.log_every, 4) for k, v in running.items()}
            rec.update(step=step, lr=round(opt.param_groups[0]["lr"], 6), elapsed_s=round(time.time() - t0, 1),
                       s_det=round(float(crit.s_det), 3), s_id=round(float(crit.s_id), 3))
            print(json.dumps(rec), flush=True)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            running = {}
        if step % args.ckpt_every == 0:
            save()
        if limit_s and time.time() - t0 > limit_s:
            print(f"time limit reached at step {step}", flush=True)
            break
    save()
    print(f"saved {last} at step {step} after {time.time() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
