"""Initialise a ``jde-small-thin`` network from a full-width ``jde-small-hcf`` export.

    python -m export.thin --from models/amot-synth-s.onnx --out runs/thin-init.pt

The thin network (:mod:`export.jde_small`, ``neck4``) shares the backbone and the stride-8..32
neck with the full one and runs its stride-4 part at half the width. Those layers are fitted
one after the other by least squares, so that the thin network reproduces the full one's
outputs as closely as a half-width stride-4 path allows (layer-wise reconstruction, as in
channel pruning; each layer is fitted on the thin network's own inputs, so it absorbs the
error of the layers before it):

1. ``reduce`` and ``fine``: the principal subspace (``neck4`` components) of the full
   network's stride-4 fused input, so ``reduce`` = that projection and ``fine`` = the
   projected skip (exact); the stride-4 lateral (linear here) is fitted to the projected lateral.
2. ``smooth.0``: its ``neck4`` most important output channels (activation std x the norm of
   the trunk weights reading them), fitted on the thin fused input (3x3 patches).
3. ``trunk``: the ``neck4`` channels the heads read most, fitted likewise.
4. the ``hm``/``wh``/``reg``/``id`` heads and the class-context branch's 3x3: fitted to the
   full network's values from the thin trunk (the context's last 1x1 is copied); with an
   ``id8`` conv (``jde-small-thin-id8``), ``id`` is fitted from the thin trunk and the
   upsampled stride-8 neck together.

Fitted on frames of ``amot synth`` scenes (seeds disjoint from validation) at the full
model's input size; written as an ``amot train`` checkpoint for ``--init`` (BatchNorm
statistics frozen, as for an ONNX init). Written here rather than taken from a pruning
library: those prune by masks inside one network; this maps one architecture onto another.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from export.jde_small import ARCHS, JDESmall, build, load_folded_onnx


def ridge(x_kd: Tensor, y_ko: Tensor, lam: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Least squares with a bias and a small ridge: (K, D) inputs, (K, O) targets ->
    weight (O, D), bias (O,) minimising ||x w^T + b - y||^2 + lam * (trace(x^T x) / D) * ||w||^2
    (the ridge scaled to the inputs' mean square; the bias is not penalised)."""
    x1 = torch.cat([x_kd, torch.ones(len(x_kd), 1, dtype=x_kd.dtype)], 1).double()
    gram = x1.T @ x1
    reg = lam * torch.trace(gram[:-1, :-1]) / x_kd.shape[1]
    gram[:-1, :-1] += reg * torch.eye(x_kd.shape[1], dtype=gram.dtype)
    sol = torch.linalg.solve(gram, x1.T @ y_ko.double())  # (D + 1, O)
    return sol[:-1].T.float(), sol[-1].float()


def patches(x_nchw: Tensor, k: int, cells: Tensor) -> Tensor:
    """(N, C, H, W) -> (K, C*k*k): the k x k neighbourhoods (zero-padded) of the flat cells."""
    cols = F.unfold(x_nchw, k, padding=k // 2) if k > 1 else x_nchw.flatten(2)
    return cols.permute(0, 2, 1).reshape(-1, cols.shape[1])[cells]


def flat(x_nchw: Tensor, cells: Tensor) -> Tensor:
    return x_nchw.permute(0, 2, 3, 1).reshape(-1, x_nchw.shape[1])[cells]


def set_conv(conv: nn.Conv2d, w_od: Tensor, b_o: Tensor, bn: nn.BatchNorm2d | None = None) -> None:
    """Put a fitted (O, C*k*k) weight and (O,) bias into ``conv`` (and its BatchNorm, which
    becomes the identity with the bias as beta, as :func:`load_folded_onnx` does)."""
    with torch.no_grad():
        w = w_od.reshape(conv.weight.shape)
        if bn is None:
            conv.weight.copy_(w), conv.bias.copy_(b_o)
            return
        conv.weight.copy_(w * (1 + bn.eps) ** 0.5)
        bn.running_mean.zero_(), bn.running_var.fill_(1.0), bn.weight.fill_(1.0), bn.bias.copy_(b_o)


def pre_act(block: nn.Sequential, x: Tensor) -> Tensor:
    """conv + BatchNorm of a ``conv_bn`` block, before its ReLU."""
    return block[1](block[0](x))


def r2(pred: Tensor, target: Tensor) -> float:
    return float(1 - ((pred - target) ** 2).sum() / ((target - target.mean(0)) ** 2).sum())


def fit_layer(x_kd: Tensor, y_ko: Tensor, conv: nn.Conv2d, bn: nn.BatchNorm2d | None = None) -> float:
    """Fit ``conv`` (and its BatchNorm) so that (K, D) inputs map to (K, O) targets; returns R^2."""
    w, b = ridge(x_kd, y_ko)
    set_conv(conv, w, b, bn)
    return r2(x_kd @ w.T + b, y_ko)


def fit_thin(full: JDESmall, thin: JDESmall, images: Tensor, num_cells: int = 60000,
             seed: int = 0) -> dict[str, float]:
    """Fit ``thin``'s stride-4 layers to ``full`` on ``images`` (N, 3, H, W); the backbone and
    the stride-8..32 neck are copied. Returns each fitted layer's R^2 on its targets."""
    thin.load_state_dict({k: v for k, v in full.state_dict().items()
                          if k.split(".")[0] in ("stem", "s4", "s8", "s16", "s32")
                          or k.startswith(("lateral.1", "lateral.2", "lateral.3", "smooth.1", "smooth.2"))},
                         strict=False)
    n4 = thin.trunk[0].out_channels
    with torch.no_grad():
        c2, c4, c8, c16, c32 = full.encode(images)
        feats = [lat(c) for lat, c in zip(full.lateral, (c4, c8, c16, c32))]
        top = feats[3]
        for level in (2, 1):
            top = full.smooth[level](F.interpolate(top, size=feats[level].shape[-2:], mode="nearest") + feats[level])
        top8 = top
        x4 = F.interpolate(top8, size=feats[0].shape[-2:], mode="nearest") + feats[0] + full.fine(c2)
        s_pre = pre_act(full.smooth[0], x4)
        s = F.relu(s_pre)
        t_pre = pre_act(full.trunk, s)
        t = F.relu(t_pre)
        heads = {name: head(t) for name, head in full.heads.items()}
        ctx_hidden = full.hm_context[0](t)
        cells = torch.randperm(x4.shape[0] * x4.shape[2] * x4.shape[3],
                               generator=torch.Generator().manual_seed(seed))[:num_cells]
        fit: dict[str, float] = {}
        # 1. the principal subspace of the fused stride-4 input
        x4_k = flat(x4, cells)
        mean = x4_k.mean(0)
        _, _, vh = torch.linalg.svd(x4_k - mean, full_matrices=False)
        proj = vh[:n4]                                               # (n4, 64)
        fit["fused input (variance kept)"] = float(((x4_k - mean) @ proj.T).var(0).sum() / x4_k.var(0).sum())
        set_conv(thin.reduce, proj, -proj @ mean)
        set_conv(thin.fine, torch.einsum("jc,cikl->jikl", proj, full.fine.weight).flatten(1), proj @ full.fine.bias)
        fit["lateral.0"] = fit_layer(flat(c4, cells), flat(feats[0], cells) @ proj.T, thin.lateral[0][0], thin.lateral[0][1])
        z = F.interpolate(thin.reduce(top8), size=feats[0].shape[-2:], mode="nearest") + thin.lateral[0](c4) + thin.fine(c2)
        # 2. smooth.0: the channels the trunk reads most
        use_s = (s.flatten(2).std((0, 2)) * full.trunk[0].weight.flatten(2).norm(dim=(0, 2))).argsort(descending=True)[:n4]
        fit["smooth.0"] = fit_layer(patches(z, 3, cells), flat(s_pre, cells)[:, use_s], thin.smooth[0][0], thin.smooth[0][1])
        s_thin = thin.smooth[0](z)
        # 3. trunk: the channels the heads read most (each head normalised to an equal say)
        readers = [h.weight.flatten(1) for h in full.heads.values()] + [full.hm_context[0].weight.flatten(2).norm(dim=2)]
        say = sum(r.norm(dim=0) / r.norm() for r in readers)
        use_t = (t.flatten(2).std((0, 2)) * say).argsort(descending=True)[:n4]
        fit["trunk"] = fit_layer(patches(s_thin, 3, cells), flat(t_pre, cells)[:, use_t], thin.trunk[0], thin.trunk[1])
        t_thin = thin.trunk(s_thin)
        # 4. heads and the class context from the thin trunk
        t_cells = flat(t_thin, cells)
        for name, head in thin.heads.items():
            if name != "id" or thin.id8 is None:
                fit[f"head {name}"] = fit_layer(t_cells, flat(heads[name], cells), head)
        if thin.id8 is not None:  # id = head(trunk) + up(id8(top8)): one least-squares fit of both
            up8 = flat(F.interpolate(top8, size=t_thin.shape[-2:], mode="nearest"), cells)
            x_kd, y_ko = torch.cat([t_cells, up8], 1), flat(heads["id"], cells)
            w, b = ridge(x_kd, y_ko)
            set_conv(thin.heads["id"], w[:, :n4], b)
            set_conv(thin.id8, w[:, n4:], torch.zeros_like(b))
            fit["head id + stride-8 id"] = r2(x_kd @ w.T + b, y_ko)
        fit["hm context"] = fit_layer(patches(t_thin, 3, cells), flat(ctx_hidden, cells), thin.hm_context[0])
        thin.hm_context[2].load_state_dict(full.hm_context[2].state_dict())
    return fit


def main(argv: list[str] | None = None) -> int:
    from amot_cli.detect.onnx_model import OnnxDetector
    from amot_cli.synth import render_frames

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from", dest="src", type=Path, default=Path("models/amot-synth-s.onnx"),
                    help="fp32 jde-small-hcf contract export")
    ap.add_argument("--out", type=Path, required=True, help="checkpoint to write (.pt)")
    ap.add_argument("--arch", default="jde-small-thin", choices=[a for a, spec in ARCHS.items() if spec.neck4],
                    help="a JDE architecture with a narrower stride-4 part")
    ap.add_argument("--frames", type=int, default=8, help="frames per preset (uav, hard, easy)")
    ap.add_argument("--seed", type=int, default=7, help="first scene seed (validation uses 1000+)")
    args = ap.parse_args(argv)

    det = OnnxDetector(args.src, threads=2)
    classes = list(det.meta.classes)
    full = build("jde-small-hcf", len(classes))
    try:
        load_folded_onnx(full, str(args.src))
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"--from {args.src}: not a jde-small-hcf export ({exc})") from None
    thin = build(args.arch, len(classes))
    full.eval(), thin.eval()
    frames = [f for k, preset in enumerate(("uav", "hard", "easy"))
              for f in render_frames(preset, seed=args.seed + k, num_frames=args.frames, stride=5)]
    images = torch.from_numpy(np.concatenate([det.preprocess(f)[0] for f in frames]))
    for name, value in fit_thin(full, thin, images).items():
        print(f"{name}: R^2 {value:.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": thin.state_dict(), "arch": args.arch, "classes": classes, "bn_frozen": True,
                "step": 0, "config": {"init": str(args.src), "input_hw": str(det.meta.input_hw)}}, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
