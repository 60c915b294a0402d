"""The bundled default network ``amot-synth-s``: a small JDE model (FairMOT heads) for CPUs.

Backbone: a compact residual CNN (stride 2..32) of depthwise-separable blocks; neck: an FPN-style
top-down path fused down to stride 4 (64 channels); heads ``hm`` (C classes, logits), ``wh``
(2: box width, height in feature cells), ``reg`` (2: sub-cell centre offset), ``id`` (128-d ReID),
each a depthwise-separable 3x3 conv + ReLU + 1x1, as FairMOT's heads but lighter.
About 1 M parameters; built for ~384x672 inputs on two CPU cores.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

DEFAULT_CLASSES = ("pedestrian", "car", "van", "truck", "bus")


def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, groups: int = 1, act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False),
                               nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SepBlock(nn.Module):
    """Residual depthwise-separable block: dw3x3 -> pw1x1 -> dw3x3 -> pw1x1, + identity."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            conv_bn(channels, channels, 3, groups=channels, act=False), conv_bn(channels, channels, 1),
            conv_bn(channels, channels, 3, groups=channels, act=False), conv_bn(channels, channels, 1, act=False))

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.body(x))


class Down(nn.Module):
    """Stride-2 transition: full 3x3 conv (cin->cout) followed by ``blocks`` SepBlocks."""

    def __init__(self, cin: int, cout: int, blocks: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(conv_bn(cin, cout, 3, 2), *[SepBlock(cout) for _ in range(blocks)])

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x)


class Head(nn.Module):
    def __init__(self, cin: int, cout: int, mid: int, bias_init: float = 0.0) -> None:
        super().__init__()
        self.dw = conv_bn(cin, cin, 3, groups=cin, act=False)
        self.pw = nn.Conv2d(cin, mid, 1)
        self.out = nn.Conv2d(mid, cout, 1)
        nn.init.constant_(self.out.bias, bias_init)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(F.relu(self.pw(self.dw(x))))


class JDESmall(nn.Module):
    """forward(images (N,3,H,W), H and W multiples of 32) -> {hm, wh, reg, id} at stride 4."""

    def __init__(self, num_classes: int = len(DEFAULT_CLASSES), reid_dim: int = 128,
                 widths: tuple[int, int, int, int, int] = (24, 48, 80, 128, 192), neck: int = 64) -> None:
        super().__init__()
        w1, w2, w3, w4, w5 = widths
        self.stem = conv_bn(3, w1, 3, 2)                                   # s2
        self.s4, self.s8 = Down(w1, w2, 1), Down(w2, w3, 2)
        self.s16, self.s32 = Down(w3, w4, 2), Down(w4, w5, 1)
        self.lateral = nn.ModuleList([conv_bn(c, neck, 1) for c in (w2, w3, w4, w5)])
        self.smooth = nn.ModuleList([nn.Sequential(conv_bn(neck, neck, 3, groups=neck, act=False),
                                                   conv_bn(neck, neck, 1)) for _ in range(3)])
        self.heads = nn.ModuleDict({
            "hm": Head(neck, num_classes, 64, bias_init=-2.19), "wh": Head(neck, 2, 64),
            "reg": Head(neck, 2, 32), "id": Head(neck, reid_dim, 128)})

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        c4 = self.s4(self.stem(x))
        c8 = self.s8(c4)
        c16 = self.s16(c8)
        c32 = self.s32(c16)
        feats = [lat(c) for lat, c in zip(self.lateral, (c4, c8, c16, c32))]
        top = feats[3]
        for level in (2, 1, 0):  # top-down: upsample, add the lateral, smooth
            top = F.interpolate(top, size=feats[level].shape[-2:], mode="nearest") + feats[level]
            top = self.smooth[level](top)
        return {name: head(top) for name, head in self.heads.items()}


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
