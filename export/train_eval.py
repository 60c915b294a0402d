"""Validation during training and the end of a run: ONNX + int8 export and its model card.

Validation runs the torch model on the first ``val_frames`` frames of every sequence of each
``--val`` folder through the runtime's own letterbox and decoder
(:class:`amot_cli.metrics.reid.ModelEvaluator`): AP50 per class and the whole-map ReID
self-localisation / identity accuracy at gaps 1 and 3. The validation score that picks
``best.pt`` is the mean of (mean AP50 over classes) and (self-localisation at gap 1).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from amot_cli.metrics.reid import EvalFrame, ModelEvaluator
from export.arch import get_arch
from export.datasets import DiskSequence, open_data_dir
from export.jde_small import count_parameters


def eval_frames(seq: DiskSequence, limit: int, min_visibility: float = 0.25):
    """The first ``limit`` frames of ``seq`` as EvalFrames (visible = visibility >= threshold)."""
    for number in seq.frames[:limit]:
        f = seq.frame(number)
        yield EvalFrame(f.image_bgr, f.boxes_xywh, f.ids, f.classes, f.visibility >= min_visibility, f.ignore_xywh)


def validate(model: torch.nn.Module, cfg, device: torch.device, echo: Callable[[str], None]) -> dict:
    """AP50 per class + ReID measures on ``cfg.val``; prints one line, returns the numbers."""
    model.eval()
    arch = get_arch(cfg.arch)
    ev = ModelEvaluator(arch.runner(model, device), arch.meta(cfg, model))
    for root in cfg.val:
        for seq in open_data_dir(root, cfg.mot_classes).sequences:
            ev.add_sequence(eval_frames(seq, cfg.val_frames))
    res = ev.result()
    ap = res["ap50"]
    loc1 = res["reid"].get(1, {}).get("self_localisation", 0.0)
    res["score"] = round(0.5 * (float(np.mean(list(ap.values()))) if ap else 0.0) + 0.5 * loc1, 4)
    reid = "  ".join(f"g{g}: self-loc {r['self_localisation']:.3f} id-acc {r['identity_accuracy']:.3f}"
                     for g, r in res["reid"].items())
    echo("val AP50 " + " ".join(f"{k} {v:.3f}" for k, v in ap.items()) + f" | {reid} | score {res['score']:.3f}")
    return res


def calibration_frames(cfg, count: int) -> list[np.ndarray]:
    """int8 calibration frames: spread over the training data on disk, else synthetic scenes."""
    if cfg.data:
        seqs = [s for d in cfg.data for s in open_data_dir(d, cfg.mot_classes).sequences]
        picks = [(s, n) for s in seqs for n in s.frames[:: max(1, len(s.frames) // max(1, count // len(seqs)))]]
        idx = np.linspace(0, len(picks) - 1, min(count, len(picks))).round().astype(int)
        return [picks[i][0].frame(picks[i][1]).image_bgr for i in dict.fromkeys(idx.tolist())]
    from amot_cli.synth import render_frames

    per = max(1, count // 3)
    return [f for k, preset in enumerate(("uav", "hard", "easy")) for f in render_frames(preset, seed=7 + k, num_frames=per, stride=7)]


def export_run(cfg, checkpoint: Path, echo: Callable[[str], None]) -> dict:
    """Export ``checkpoint`` to ``out/model.onnx`` (+ ``model-int8.onnx``) and write MODEL_CARD.md."""
    from export.quantize import quantize_int8

    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    arch = get_arch(ck.get("arch", cfg.arch))
    model = arch.build(cfg)
    model.load_state_dict(ck["model"])
    model.eval()
    source = (f"amot train: {cfg.arch} ({count_parameters(model)} params), init {cfg.init}, "
              f"{checkpoint.name} step {ck['step']}")
    fp32 = cfg.out / "model.onnx"
    echo(f"wrote {arch.export(cfg, model, fp32, source)}")
    files = [fp32]
    if cfg.int8:
        q = quantize_int8(fp32, cfg.out / "model-int8.onnx", calibration_frames(cfg, cfg.calib_frames))
        echo(f"wrote {q.path} (int8, {q.calib_frames} calibration frames)")
        files.append(Path(q.path))
    records = [json.loads(line) for line in (cfg.out / "train.log").read_text().splitlines() if line.strip()]
    losses = [r for r in records if "loss" in r]
    vals = [r for r in records if "val" in r]
    card = [f"# {cfg.out.name}: trained by `amot train`", "",
            f"Command: `{cfg.command or 'amot train ...'}`", "",
            f"- architecture `{cfg.arch}`, {count_parameters(model)} parameters, classes {list(ck['classes'])}, "
            f"input {cfg.input_hw[1]}x{cfg.input_hw[0]}, crops {cfg.crop_hw[1]}x{cfg.crop_hw[0]} (WxH)",
            f"- init `{cfg.init}`, freeze `{cfg.freeze}`, BatchNorm "
            + (("statistics frozen" if ck.get("bn_frozen") else "statistics trained") if arch.batchnorm
               else "folded into the convolutions (none to train)"),
            f"- data: {', '.join(map(str, cfg.data)) or 'synthetic stream only'}; synthetic share "
            f"{cfg.synth_ratio if cfg.synth_ratio is not None else (0.0 if cfg.data else 1.0)}",
            *arch.describe(cfg),
            f"- {ck['step']} steps of {cfg.batch} pairs (gap 1..{cfg.max_gap}), AdamW lr {cfg.lr}, device {cfg.device}, "
            f"{ck.get('elapsed_s', 0) / 60:.1f} min; exported from `{checkpoint.name}`"]
    if losses:
        card.append(f"- last logged losses (step {losses[-1]['step']}): "
                    + ", ".join(f"{k} {losses[-1][k]}" for k in ("loss", *arch.loss_terms)))
    if vals:
        card += ["", "## Validation", "", f"On {', '.join(map(str, cfg.val))} (first {cfg.val_frames} frames per sequence):", ""]
        card += [f"- step {v['step']}: AP50 {v['val']['ap50']}, ReID {v['val']['reid']}, score {v['val']['score']}" for v in vals]
    card += ["", "## Files", ""] + [f"- `{p.name}` ({p.stat().st_size / 1e6:.1f} MB)" for p in files]
    (cfg.out / "MODEL_CARD.md").write_text("\n".join(card) + "\n")
    return {"onnx": [str(p) for p in files], "checkpoint": str(checkpoint), "step": ck["step"],
            "last_losses": losses[-1] if losses else {}, "val": vals[-1]["val"] if vals else {}}
