"""Train a detector + appearance model on pairs of frames: the loop behind ``amot train``.

Data: the synthetic stream and/or annotated sequences on disk (:mod:`export.datasets`), drawn
as pairs by the one sampler (:mod:`export.pairs`). The architecture is a parameter
(:mod:`export.arch`): the small JDE nets scored by :class:`export.losses.PairLoss` (detection +
whole-map ReID + InfoNCE [+ identity classifier]), or the COCO NanoDet fine-tuned with GFL
losses (:mod:`export.train_nanodet`). Checkpoints ``last.pt`` (every
``ckpt_every`` steps and at the end) and ``best.pt`` (best validation score) hold the model,
the loss module, the optimiser, the step and the config, so ``resume`` continues a run;
``train.log`` gets one JSON line per log interval and per validation. At the end the best (or
last) weights are exported to ``model.onnx`` + ``model-int8.onnx`` with a ``MODEL_CARD.md``
(:mod:`export.train_eval`).
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from amot_cli.detect.model_meta import VISDRONE_CATEGORY
from amot_cli.errors import AmotError
from export.arch import get_arch, initialise, transfer_hm  # noqa: F401 - the JDE init, re-exported
from export.checkpoint import apply_state_dict, read_run_checkpoint
from export.datasets import DataSource, SynthSource, open_data_dir
from export.jde_small import DEFAULT_CLASSES, count_parameters, freeze_batchnorm
from export.pairs import PairSampler, SamplerConfig


@dataclass
class TrainConfig:
    """One training run. Sizes (H, W) in px; ``batch`` counts pairs (2 frames each)."""

    out: Path
    data: list[Path] = field(default_factory=list)
    synth_ratio: float | None = None        # share of synthetic pairs; None: 1 without --data, else 0
    synth_presets: dict[str, float] = field(default_factory=lambda: {"uav": 0.6, "hard": 0.25, "easy": 0.15})
    synth_vehicle_shares: tuple[float, float, float, float] | None = None
    mot_classes: str = "visdrone"
    init: str = "synth"                     # synth | coco | none | PATH.pt | PATH.onnx
    arch: str = "jde-small"                 # one of export.arch.arch_names()
    weights: Path | None = None             # nanodet: the TF.js weights package (npm tarball)
    classes: tuple[str, ...] = DEFAULT_CLASSES
    input_hw: tuple[int, int] = (384, 672)
    crop_hw: tuple[int, int] = (256, 448)
    steps: int | None = None
    epochs: float | None = None
    batch: int = 4
    lr: float = 1e-3
    warmup: int = 100
    device: str = "cpu"
    freeze: str = "none"                    # none | backbone
    id_classifier: bool = False
    num_ids: int = 20000
    tau: float = 0.07
    class_weights: dict[str, float] = field(default_factory=dict)
    other_class_weight: float = 1.0         # heatmap negatives on other classes' objects (1 = FairMOT)
    other_class_among: tuple[str, ...] = ()  # the classes that compete so; () = all
    box_iou_weight: float = 0.0             # GIoU loss on the centre cell's box (0 = FairMOT's L1 only)
    neighbour_box_weight: float = 0.0       # the box losses at the 8 cells around each centre too (0 = FairMOT)
    max_gap: int = 10
    val: list[Path] = field(default_factory=list)
    val_every: int = 500
    val_frames: int = 40
    resume: bool = False
    seed: int = 0
    threads: int = 2
    workers: int = 1
    log_every: int = 20
    ckpt_every: int = 200
    time_limit_min: float = 0.0
    int8: bool = True
    calib_frames: int = 48
    command: str = ""                       # how the run was started (for the model card)


def lr_at(step: int, total: int, base: float, warmup: int = 200, time_fraction: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to 1 % over the run; the run's progress is the larger of
    the step fraction and the fraction of the time limit used, so a time-limited run still ends
    at the low learning rate."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = max((step - warmup) / max(1, total - warmup), time_fraction)
    return 1e-2 * base + (base - 1e-2 * base) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def build_sources(cfg: TrainConfig, seed: int) -> tuple[list[DataSource], list[float]]:
    disk = [open_data_dir(d, cfg.mot_classes) for d in cfg.data]
    ratio = cfg.synth_ratio if cfg.synth_ratio is not None else (0.0 if disk else 1.0)
    if not disk and ratio <= 0:
        raise AmotError("nothing to train on: give --data DIR or a positive --synth-ratio")
    sources: list[DataSource] = []
    weights: list[float] = []
    if ratio > 0:
        over = {"vehicle_shares": cfg.synth_vehicle_shares} if cfg.synth_vehicle_shares else {}
        sources.append(SynthSource(seed, cfg.synth_presets, overrides=over))
        weights.append(ratio if disk else 1.0)
    frames = [sum(len(s.frames) for s in d.sequences) for d in disk]
    for d, n in zip(disk, frames):  # disk sources share the rest in proportion to their frames
        sources.append(d)
        weights.append((1 - ratio) * n / sum(frames))
    return sources, weights


class _Batches(IterableDataset):
    def __init__(self, cfg: TrainConfig, seed: int) -> None:
        self.cfg, self.seed = cfg, seed

    def __iter__(self):
        info = get_worker_info()
        if info is not None:  # one of many loader processes: one OpenCV thread each (torch sets its
            cv2.setNumThreads(1)  # own to 1 there), or N workers start N x cores threads
        seed = self.seed * 1000 + (info.id if info else 0)
        sources, weights = build_sources(self.cfg, seed)
        scfg = SamplerConfig(input_hw=self.cfg.input_hw, crop_hw=self.cfg.crop_hw, max_gap=self.cfg.max_gap,
                             num_ids=self.cfg.num_ids, pad_value=get_arch(self.cfg.arch).pad_value)
        sampler = PairSampler(sources, self.cfg.classes, scfg, weights, seed)
        while True:
            yield {k: torch.from_numpy(v) for k, v in sampler.batch(self.cfg.batch).items()}


def total_steps(cfg: TrainConfig) -> int:
    if cfg.steps is not None:
        return cfg.steps
    if cfg.epochs is None:
        raise AmotError("give --steps N or --epochs N")
    if not cfg.data:
        raise AmotError("--epochs needs --data (the synthetic stream is endless); use --steps")
    frames = sum(len(s.frames) for d in cfg.data for s in open_data_dir(d, cfg.mot_classes).sequences)
    return max(1, math.ceil(cfg.epochs * frames / (2 * cfg.batch)))


def _unwrapped(loader: DataLoader):
    """Iterate ``loader``; an AmotError raised in a worker comes out as its own one line."""
    it = iter(loader)
    while True:
        try:
            yield next(it)
        except StopIteration:
            return
        except AmotError as exc:
            raise AmotError(str(exc).strip().splitlines()[-1].removeprefix("amot_cli.errors.AmotError: ")) from None


def run_training(cfg: TrainConfig, echo: Callable[[str], None] = print) -> dict:
    """Train, validate, checkpoint and export; returns a summary (paths, last losses, val)."""
    from export.train_eval import export_run, validate

    arch = get_arch(cfg.arch)
    unknown = [c for c in cfg.classes if c not in VISDRONE_CATEGORY]
    if unknown:
        raise AmotError(f"unknown class name(s) {', '.join(unknown)} (VisDrone names: {', '.join(VISDRONE_CATEGORY)})")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise AmotError("--device cuda: torch sees no CUDA device (install a CUDA build of torch 2.13)")
    device = torch.device(cfg.device)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    for d in [*cfg.data, *cfg.val]:  # annotation errors surface here, as one line, not from a worker
        open_data_dir(d, cfg.mot_classes)  # or at the first validation
    if not cfg.data and cfg.synth_ratio is not None and cfg.synth_ratio <= 0:
        raise AmotError("nothing to train on: give --data DIR or a positive --synth-ratio")
    steps_total = total_steps(cfg)
    model = arch.build(cfg)
    crit = arch.criterion(cfg, model)
    last, best = cfg.out / "last.pt", cfg.out / "best.pt"
    step, elapsed_before, best_score, ck = 0, 0.0, -1.0, None
    if cfg.resume:
        if not last.is_file():
            raise AmotError(f"--resume: {last} does not exist (nothing to continue)")
        ck = read_run_checkpoint(last, "--resume")
        if ck.get("arch", cfg.arch) != cfg.arch:
            raise AmotError(f"--resume: {last} is a {ck['arch']} run; resume it with --arch {ck['arch']}")
        apply_state_dict(model, ck["model"], f"--resume: {last}", f"--arch {cfg.arch}")
        crit.load_state_dict(ck["loss"])
        step, elapsed_before = ck["step"], float(ck.get("elapsed_s", 0.0))
        best_score, bn_frozen = float(ck.get("best_score", -1.0)), bool(ck.get("bn_frozen", False))
        echo(f"resumed {last} at step {step}")
    else:
        stale = [p.name for p in (last, best, cfg.out / "train.log") if p.exists()]
        if stale:
            raise AmotError(f"--out {cfg.out} already holds a run ({', '.join(stale)}): give --resume to "
                            "continue it, or another --out")
        bn_frozen = arch.initialise(cfg, model, echo)
    cfg.out.mkdir(parents=True, exist_ok=True)  # only once the run is set up: a failed start leaves nothing
    if cfg.freeze == "backbone":
        for p in arch.backbone(model):
            p.requires_grad_(False)
    model.to(device)
    crit.to(device)
    params = [p for p in list(model.parameters()) + list(crit.parameters()) if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-4)
    if ck is not None:
        opt.load_state_dict(ck["optimizer"])
    echo(f"{cfg.arch}: {count_parameters(model)} params ({sum(p.numel() for p in params)} trained), classes {', '.join(cfg.classes)}; "
         f"steps {step} -> {steps_total}, {cfg.batch} pairs a batch, device {device}")
    loader = DataLoader(_Batches(cfg, cfg.seed + step), batch_size=None, num_workers=cfg.workers,
                        prefetch_factor=2 if cfg.workers else None, persistent_workers=bool(cfg.workers))
    t0 = time.time() - elapsed_before
    limit_s = cfg.time_limit_min * 60
    log = open(cfg.out / "train.log", "a")

    def record(rec: dict) -> None:
        log.write(json.dumps(rec) + "\n")
        log.flush()

    def save(path: Path, score: float) -> None:
        tmp = path.with_suffix(".pt.tmp")
        torch.save({"model": model.state_dict(), "loss": crit.state_dict(), "optimizer": opt.state_dict(),
                    "step": step, "elapsed_s": time.time() - t0, "best_score": score, "bn_frozen": bn_frozen,
                    "config": {k: str(v) for k, v in asdict(cfg).items()}, "classes": list(cfg.classes),
                    "arch": cfg.arch}, tmp)
        os.replace(tmp, path)

    def train_mode() -> None:
        model.train()
        if bn_frozen:
            freeze_batchnorm(model)

    train_mode()
    running: dict[str, float] = {}
    t_log, step_log = time.time(), step
    val_result: dict = {}
    for batch in _unwrapped(loader):
        if step >= steps_total:
            break
        frac = (time.time() - t0) / limit_s if limit_s else 0.0
        for g in opt.param_groups:
            g["lr"] = lr_at(step, steps_total, cfg.lr, cfg.warmup, frac)
        batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        loss, parts = crit(arch.train_outputs(model, batch["images"]), batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        step += 1
        for k, v in parts.items():
            running[k] = running.get(k, 0.0) + v
        if step % cfg.log_every == 0 or step == steps_total:
            n = step - step_log
            rate = n / max(time.time() - t_log, 1e-9)
            rec = {k: round(v / n, 4) for k, v in running.items()}
            eta = (steps_total - step) / max(rate, 1e-9)
            if limit_s:
                eta = min(eta, max(0.0, limit_s - (time.time() - t0)))
            rec.update(step=step, lr=round(opt.param_groups[0]["lr"], 6), it_s=round(rate, 3),
                       elapsed_s=round(time.time() - t0, 1), eta_s=round(eta))
            record(rec)
            terms = " ".join(f"{k} {rec[k]:.3f}" for k in arch.loss_terms)
            echo(f"step {step}/{steps_total}  loss {rec['loss']:.3f} ({terms})  {rate:.2f} it/s  "
                 f"ETA {int(eta // 60)}m{int(eta % 60):02d}s")
            running, t_log, step_log = {}, time.time(), step
        if cfg.val and (step % cfg.val_every == 0 or step == steps_total):
            val_result = validate(model, cfg, device, echo)
            record({"step": step, "val": val_result})
            train_mode()
            if val_result["score"] > best_score:
                best_score = val_result["score"]
                save(best, best_score)
        if step % cfg.ckpt_every == 0:
            save(last, best_score)
        if limit_s and time.time() - t0 > limit_s:
            echo(f"time limit reached at step {step}")
            if cfg.val and step % cfg.val_every != 0:
                val_result = validate(model, cfg, device, echo)
                record({"step": step, "val": val_result})
                if val_result["score"] > best_score:
                    best_score = val_result["score"]
                    save(best, best_score)
            break
    save(last, best_score)
    log.close()
    echo(f"saved {last} at step {step} after {time.time() - t0:.0f} s")
    return export_run(cfg, best if best.exists() else last, echo)
