"""FairMOT's DLA-34 ``DLASeg`` network (DCNv2 variant), state-dict compatible with published
FairMOT / AMOT checkpoints.

Architecture (facts from FairMOT's ``pose_dla_dcn.py``): a DLA-34 backbone (levels
[1, 1, 1, 2, 2, 1], channels [16, 32, 64, 128, 256, 512], BasicBlock, hierarchical Trees
with Root aggregation), a ``DLAUp`` iterative deep aggregation over strides 4..32 and an
``IDAUp`` that merges strides 4, 8, 16 — both built from 3x3 deformable conv "proj"/"node"
blocks and depthwise bilinear ``ConvTranspose2d`` "up" layers — then one head per output:
3x3 conv 64 -> ``head_conv`` + ReLU + 1x1 conv. All outputs are at stride ``down_ratio`` = 4.

Input: [N, 3, H, W] RGB in [0, 1] (no mean/std), H and W multiples of 32.
Output: dict head name -> [N, C_head, H/4, W/4]; ``hm`` is raw logits (no sigmoid).

Parameter names match the reference exactly (``base.level3.tree1.root.conv.weight``,
``dla_up.ida_0.proj_1.conv.conv_offset_mask.weight``, ``hm.2.bias``...). The reference
also carries an ImageNet classifier ``base.fc`` that the detector never uses; we leave it
out (``export.checkpoint`` drops it on load).
"""
from __future__ import annotations

import copy
import math
from collections.abc import Mapping

import torch
from torch import Tensor, nn

from export.dcn import DCN

BN_MOMENTUM = 0.1
DLA34_LEVELS = (1, 1, 1, 2, 2, 1)
DLA34_CHANNELS = (16, 32, 64, 128, 256, 512)
# AMOT's VisDrone heads; FairMOT's option order: hm, wh, id, then reg.
AMOT_HEADS: dict[str, int] = {"hm": 10, "wh": 2, "id": 128, "reg": 2}
HM_BIAS_INIT = -2.19


def _bn(channels: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(channels, momentum=BN_MOMENTUM)


class BasicBlock(nn.Module):
    """Two 3x3 conv-BN layers with a residual; [N, C_in, H, W] -> [N, C_out, H/s, W/s]."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=dilation,
                               dilation=dilation, bias=False)
        self.bn1 = _bn(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=1, padding=dilation,
                               dilation=dilation, bias=False)
        self.bn2 = _bn(planes)

    def forward(self, x: Tensor, residual: Tensor | None = None) -> Tensor:
        residual = x if residual is None else residual
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + residual)


class Root(nn.Module):
    """Aggregation node: 1x1 conv-BN-ReLU over the channel concatenation of its children."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int,
                 residual: bool) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1, stride=1, bias=False,
                              padding=(kernel_size - 1) // 2)
        self.bn = _bn(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.residual = residual

    def forward(self, *children: Tensor) -> Tensor:
        x = self.bn(self.conv(torch.cat(children, 1)))
        if self.residual:
            x = x + children[0]
        return self.relu(x)


class Tree(nn.Module):
    """Hierarchical DLA tree of ``levels`` depth; [N, C_in, H, W] -> [N, C_out, H/s, W/s]."""

    def __init__(self, levels: int, in_channels: int, out_channels: int, stride: int = 1,
                 level_root: bool = False, root_dim: int = 0, root_kernel_size: int = 1,
                 dilation: int = 1, root_residual: bool = False) -> None:
        super().__init__()
        if root_dim == 0:
            root_dim = 2 * out_channels
        if level_root:
            root_dim += in_channels
        self.tree1: nn.Module
        self.tree2: nn.Module
        if levels == 1:
            self.tree1 = BasicBlock(in_channels, out_channels, stride, dilation=dilation)
            self.tree2 = BasicBlock(out_channels, out_channels, 1, dilation=dilation)
            self.root = Root(root_dim, out_channels, root_kernel_size, root_residual)
        else:
            self.tree1 = Tree(levels - 1, in_channels, out_channels, stride, root_dim=0,
                              root_kernel_size=root_kernel_size, dilation=dilation,
                              root_residual=root_residual)
            self.tree2 = Tree(levels - 1, out_channels, out_channels,
                              root_dim=root_dim + out_channels,
                              root_kernel_size=root_kernel_size, dilation=dilation,
                              root_residual=root_residual)
        self.level_root = level_root
        self.levels = levels
        self.downsample = nn.MaxPool2d(stride, stride=stride) if stride > 1 else None
        self.project = (nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, bias=False),
                                      _bn(out_channels))
                        if in_channels != out_channels else None)

    def forward(self, x: Tensor, children: list[Tensor] | None = None) -> Tensor:
        children = [] if children is None else children
        bottom = self.downsample(x) if self.downsample is not None else x
        if self.level_root:
            children.append(bottom)
        if self.levels == 1:
            # Only a BasicBlock consumes the projected residual (a sub-tree makes its own).
            residual = self.project(bottom) if self.project is not None else bottom
            x1 = self.tree1(x, residual)
            x2 = self.tree2(x1)
            return self.root(x2, x1, *children)
        x1 = self.tree1(x)
        children.append(x1)
        return self.tree2(x1, children=children)


class DLA(nn.Module):
    """DLA backbone; [N, 3, H, W] -> 6 maps at strides 1, 2, 4, 8, 16, 32."""

    def __init__(self, levels: tuple[int, ...] = DLA34_LEVELS,
                 channels: tuple[int, ...] = DLA34_CHANNELS,
                 residual_root: bool = False) -> None:
        super().__init__()
        self.channels = list(channels)
        self.base_layer = nn.Sequential(
            nn.Conv2d(3, channels[0], 7, stride=1, padding=3, bias=False),
            _bn(channels[0]), nn.ReLU(inplace=True))
        self.level0 = self._conv_level(channels[0], channels[0], levels[0])
        self.level1 = self._conv_level(channels[0], channels[1], levels[1], stride=2)
        self.level2 = Tree(levels[2], channels[1], channels[2], 2, level_root=False,
                           root_residual=residual_root)
        self.level3 = Tree(levels[3], channels[2], channels[3], 2, level_root=True,
                           root_residual=residual_root)
        self.level4 = Tree(levels[4], channels[3], channels[4], 2, level_root=True,
                           root_residual=residual_root)
        self.level5 = Tree(levels[5], channels[4], channels[5], 2, level_root=True,
                           root_residual=residual_root)

    @staticmethod
    def _conv_level(inplanes: int, planes: int, convs: int, stride: int = 1) -> nn.Sequential:
        modules: list[nn.Module] = []
        for i in range(convs):
            modules += [nn.Conv2d(inplanes, planes, 3, stride=stride if i == 0 else 1,
                                  padding=1, bias=False),
                        _bn(planes), nn.ReLU(inplace=True)]
            inplanes = planes
        return nn.Sequential(*modules)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.base_layer(x)
        outs = []
        for level in (self.level0, self.level1, self.level2, self.level3, self.level4,
                      self.level5):
            x = level(x)
            outs.append(x)
        return outs


class DeformConvBlock(nn.Module):
    """3x3 DCN + BN + ReLU (the reference's ``DeformConv``); keeps its key names."""

    def __init__(self, chi: int, cho: int) -> None:
        super().__init__()
        self.actf = nn.Sequential(_bn(cho), nn.ReLU(inplace=True))
        self.conv = DCN(chi, cho, kernel_size=3, stride=1, padding=1, dilation=1,
                        deformable_groups=1)

    def forward(self, x: Tensor) -> Tensor:
        return self.actf(self.conv(x))


def fill_up_weights(up: nn.ConvTranspose2d) -> None:
    """Initialise a depthwise transposed conv as bilinear upsampling."""
    w = up.weight.data
    f = math.ceil(w.size(2) / 2)
    c = (2 * f - 1 - f % 2) / (2.0 * f)
    for i in range(w.size(2)):
        for j in range(w.size(3)):
            w[0, 0, i, j] = (1 - math.fabs(i / f - c)) * (1 - math.fabs(j / f - c))
    w[1:, 0] = w[0, 0]


class IDAUp(nn.Module):
    """Iterative deep aggregation: merges maps ``startp+1..endp-1`` into their predecessor.

    ``channels[i]`` is the width of the i-th merged map, ``up_f[i]`` its stride relative to
    the first; all are projected to ``o`` channels and upsampled by ``up_f[i]``.
    """

    def __init__(self, o: int, channels: list[int], up_f: list[int]) -> None:
        super().__init__()
        for i in range(1, len(channels)):
            f = int(up_f[i])
            up = nn.ConvTranspose2d(o, o, f * 2, stride=f, padding=f // 2, output_padding=0,
                                    groups=o, bias=False)
            fill_up_weights(up)
            setattr(self, f"proj_{i}", DeformConvBlock(channels[i], o))
            setattr(self, f"up_{i}", up)
            setattr(self, f"node_{i}", DeformConvBlock(o, o))

    def forward(self, layers: list[Tensor], startp: int, endp: int) -> None:
        """Updates ``layers[startp+1:endp]`` in place."""
        for i in range(startp + 1, endp):
            j = i - startp
            layers[i] = getattr(self, f"up_{j}")(getattr(self, f"proj_{j}")(layers[i]))
            layers[i] = getattr(self, f"node_{j}")(layers[i] + layers[i - 1])


class DLAUp(nn.Module):
    """Deep layer aggregation decoder over the backbone maps from ``startp`` on."""

    def __init__(self, startp: int, channels: list[int], scales: list[int]) -> None:
        super().__init__()
        self.startp = startp
        in_channels = list(channels)
        scales = list(scales)
        for i in range(len(channels) - 1):
            j = -i - 2
            setattr(self, f"ida_{i}", IDAUp(channels[j], in_channels[j:],
                                             [s // scales[j] for s in scales[j:]]))
            scales[j + 1:] = [scales[j]] * len(scales[j + 1:])
            in_channels[j + 1:] = [channels[j]] * len(in_channels[j + 1:])

    def forward(self, layers: list[Tensor]) -> list[Tensor]:
        layers = list(layers)
        out = [layers[-1]]
        for i in range(len(layers) - self.startp - 1):
            getattr(self, f"ida_{i}")(layers, len(layers) - i - 2, len(layers))
            out.insert(0, layers[-1])
        return out


class DLASeg(nn.Module):
    """FairMOT's DLA-34 JDE network: [N, 3, H, W] -> {head: [N, C, H/4, W/4]}."""

    def __init__(self, heads: Mapping[str, int], down_ratio: int = 4, final_kernel: int = 1,
                 last_level: int = 5, head_conv: int = 256) -> None:
        super().__init__()
        if down_ratio not in (2, 4, 8, 16):
            raise ValueError(f"down_ratio must be 2, 4, 8 or 16, not {down_ratio}")
        self.first_level = int(math.log2(down_ratio))
        self.last_level = last_level
        self.base = DLA()
        channels = self.base.channels
        scales = [2 ** i for i in range(len(channels[self.first_level:]))]
        self.dla_up = DLAUp(self.first_level, channels[self.first_level:], scales)
        out_channel = channels[self.first_level]
        self.ida_up = IDAUp(out_channel, channels[self.first_level:self.last_level],
                            [2 ** i for i in range(self.last_level - self.first_level)])
        self.heads = dict(heads)
        for head, classes in self.heads.items():
            setattr(self, head, self._make_head(out_channel, classes, head_conv, final_kernel,
                                                "hm" in head))

    @staticmethod
    def _make_head(cin: int, classes: int, head_conv: int, final_kernel: int,
                   is_heatmap: bool) -> nn.Module:
        last = nn.Conv2d(head_conv if head_conv > 0 else cin, classes, final_kernel,
                         stride=1, padding=final_kernel // 2, bias=True)
        fc: nn.Module = last
        if head_conv > 0:
            first = nn.Conv2d(cin, head_conv, 3, padding=1, bias=True)
            nn.init.zeros_(first.bias)
            fc = nn.Sequential(first, nn.ReLU(inplace=True), last)
        nn.init.constant_(last.bias, HM_BIAS_INIT if is_heatmap else 0.0)
        return fc

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        x_levels = self.dla_up(self.base(x))
        y = [x_levels[i].clone() for i in range(self.last_level - self.first_level)]
        self.ida_up(y, 0, len(y))
        return {head: getattr(self, head)(y[-1]) for head in self.heads}


def build_dla34(heads: Mapping[str, int] | None = None, head_conv: int = 256,
                down_ratio: int = 4) -> DLASeg:
    """FairMOT/AMOT DLA-34 (``get_pose_net(34, heads)``) with random init, in eval mode.

    ``heads`` defaults to AMOT's {"hm": 10, "wh": 2, "id": 128, "reg": 2}.
    """
    model = DLASeg(dict(AMOT_HEADS if heads is None else heads), down_ratio=down_ratio,
                   final_kernel=1, last_level=5, head_conv=head_conv)
    return model.eval()


@torch.no_grad()
def fold_dcn_batchnorm(model: nn.Module) -> nn.Module:
    """Copy of ``model`` (eval) with each DCN's BatchNorm folded into the DCN weight/bias.

    Inference only: ``BN(DCN(x)) = DCN'(x)`` with ``W' = W * s``, ``b' = (b - mean) * s +
    beta``, ``s = gamma / sqrt(var + eps)``; the BN becomes an Identity (so the copy's
    state_dict no longer matches checkpoints). ONNX has no DeformConv+BN fusion, so this
    saves one full-map pass per DCN block and keeps BN parameters out of quantization.
    """
    folded = copy.deepcopy(model).eval()
    for block in folded.modules():
        if not isinstance(block, DeformConvBlock) or not isinstance(block.actf[0], nn.BatchNorm2d):
            continue
        bn, dcn = block.actf[0], block.conv
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        dcn.weight.mul_(scale.view(-1, 1, 1, 1))
        dcn.bias.copy_((dcn.bias - bn.running_mean) * scale + bn.bias)
        block.actf[0] = nn.Identity()
    return folded
