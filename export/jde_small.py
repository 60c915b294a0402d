"""The bundled default network ``amot-synth-s``: a small JDE model (FairMOT heads) for CPUs.

Backbone: a compact ResNet (BasicBlocks, stride 2..32, widths 16-192); neck: an FPN-style
top-down path fused down to stride 4 (64 channels) and a shared 3x3 trunk; heads ``hm``
(C classes, logits), ``wh`` (2: box width, height in feature cells), ``reg`` (2: sub-cell
centre offset) and ``id`` (128-d ReID) as 1x1 convs. About 1.6 M parameters.

``hm_hidden > 0`` (arch ``jde-small-hc``) adds a class-context branch beside the ``hm`` 1x1:
3x3 conv (neck -> hm_hidden) + ReLU + 1x1 (hm_hidden -> C), summed into the ``hm`` logits -- the
per-head 3x3 of FairMOT's heads, for ``hm`` only, where a found object's class is in doubt
(van against car). Its last conv starts at zero, so a ``jde-small`` file loaded into it gives
exactly that file's outputs until training moves the branch.

``fine`` (arch ``jde-small-hcf``) adds a stride-2 skip into the stride-4 neck: a 2x2 conv, stride
2, from the stem's output (stride 2) to the neck width, summed into the stride-4 lateral, so the
heads see the four stride-2 cells under each of their cells (the sub-cell layout of a small
object). It starts at zero too, so a ``jde-small-hc`` file loads into it unchanged.

``neck4 < neck`` (arch ``jde-small-thin``) runs the stride-4 part narrower: the top-down path
is projected to ``neck4`` channels at stride 8 by a linear 1x1 (``reduce``) before the last
upsampling, and the stride-4 lateral, skip, smooth, trunk, heads and class context all work
at ``neck4``. At 32 of 64 channels the stride-4 convs cost a quarter, which buys a larger
input: see :mod:`export.thin` for the initialisation from a full-width model.

``id8`` (arch ``jde-small-thin-id8``) lets the ``id`` head read the 64-channel stride-8 neck too:
a 1x1 conv (neck -> reid_dim) at stride 8, upsampled (nearest) and summed into the ``id`` 1x1's
output, so the embedding is not carried by the narrow stride-4 trunk alone. It starts at zero,
so a ``jde-small-thin`` file loads into it unchanged.

``hm8 > 0`` (arch ``jde-small-thin-id8-hc8``) gives the class decision the 64-channel stride-8
neck too: a second class-context branch, 1x1 conv (neck -> hm8) + ReLU + 1x1 (hm8 -> C) at
stride 8, upsampled (nearest) and summed into the ``hm`` logits. The thin net's own class
context reads only the 32-channel trunk, and its measured losses were van/car confusions. 1x1,
not 3x3: a 3x3 (64 -> 32) there put the int8 network at x1.20 of stage 8's, issue 10's cap
(``benchmarks/results/trial_stage11c_hc8/``); the stride-8 neck's own receptive field is wide.
Its last conv starts at zero, so a ``jde-small-thin-id8`` file loads into it unchanged.

Plain 3x3 convolutions rather than depthwise-separable ones: measured here with onnxruntime
on 2 cores at 384x672, a depthwise-separable variant of similar cost gained nothing from int8
(QDQ depthwise kernels are memory-bound), while this design runs ~2.5x faster in int8.
"""
from __future__ import annotations

from typing import NamedTuple

from torch import Tensor, nn
from torch.nn import functional as F

DEFAULT_CLASSES = ("pedestrian", "car", "van", "truck", "bus")


def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class BasicBlock(nn.Module):
    """ResNet basic block: 3x3 -> 3x3, + identity."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.a, self.b = conv_bn(channels, channels), conv_bn(channels, channels, act=False)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.b(self.a(x)))


def stage(cin: int, cout: int, blocks: int) -> nn.Sequential:
    """Stride-2 3x3 conv (cin -> cout) followed by ``blocks`` BasicBlocks."""
    return nn.Sequential(conv_bn(cin, cout, 3, 2), *[BasicBlock(cout) for _ in range(blocks)])


class JDESmall(nn.Module):
    """forward(images (N,3,H,W), H and W multiples of 32) -> {hm, wh, reg, id} at stride 4."""

    def __init__(self, num_classes: int = len(DEFAULT_CLASSES), reid_dim: int = 128,
                 widths: tuple[int, int, int, int, int] = (16, 32, 64, 128, 192), neck: int = 64,
                 hm_hidden: int = 0, fine: bool = False, neck4: int = 0, id8: bool = False,
                 hm8: int = 0) -> None:
        super().__init__()
        w1, w2, w3, w4, w5 = widths
        n4 = neck4 or neck  # channels of the stride-4 part
        self.stem = conv_bn(3, w1, 3, 2)                                   # s2
        self.s4, self.s8, self.s16, self.s32 = stage(w1, w2, 1), stage(w2, w3, 1), stage(w3, w4, 1), stage(w4, w5, 1)
        self.reduce: nn.Conv2d | None = nn.Conv2d(neck, n4, 1) if n4 != neck else None
        # a narrower stride-4 lateral is linear: it is fitted to a projection (export.thin)
        self.lateral = nn.ModuleList([conv_bn(w2, n4, 1, act=self.reduce is None),
                                      *(conv_bn(c, neck, 1) for c in (w3, w4, w5))])
        self.smooth = nn.ModuleList([conv_bn(n, n, 3) for n in (n4, neck, neck)])
        self.trunk = conv_bn(n4, n4, 3)
        self.heads = nn.ModuleDict({"hm": nn.Conv2d(n4, num_classes, 1), "wh": nn.Conv2d(n4, 2, 1),
                                    "reg": nn.Conv2d(n4, 2, 1), "id": nn.Conv2d(n4, reid_dim, 1)})
        nn.init.constant_(self.heads["hm"].bias, -2.19)  # CenterNet/FairMOT prior
        self.hm_context: nn.Sequential | None = None
        if hm_hidden:
            self.hm_context = nn.Sequential(nn.Conv2d(n4, hm_hidden, 3, 1, 1), nn.ReLU(inplace=True),
                                            nn.Conv2d(hm_hidden, num_classes, 1))
            nn.init.zeros_(self.hm_context[2].weight), nn.init.zeros_(self.hm_context[2].bias)
        self.fine: nn.Conv2d | None = None
        if fine:
            self.fine = nn.Conv2d(w1, n4, 2, 2)
            nn.init.zeros_(self.fine.weight), nn.init.zeros_(self.fine.bias)
        self.id8: nn.Conv2d | None = None
        if id8:
            self.id8 = nn.Conv2d(neck, reid_dim, 1)
            nn.init.zeros_(self.id8.weight), nn.init.zeros_(self.id8.bias)
        self.hm8: nn.Sequential | None = None
        if hm8:
            self.hm8 = nn.Sequential(nn.Conv2d(neck, hm8, 1), nn.ReLU(inplace=True),
                                     nn.Conv2d(hm8, num_classes, 1))
            nn.init.zeros_(self.hm8[2].weight), nn.init.zeros_(self.hm8[2].bias)

    def encode(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The backbone's outputs at strides 2, 4, 8, 16, 32."""
        c2 = self.stem(x)
        c4 = self.s4(c2)
        c8 = self.s8(c4)
        c16 = self.s16(c8)
        return c2, c4, c8, c16, self.s32(c16)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        c2, c4, c8, c16, c32 = self.encode(x)
        feats = [lat(c) for lat, c in zip(self.lateral, (c4, c8, c16, c32))]
        if self.fine is not None:
            feats[0] = feats[0] + self.fine(c2)
        top = feats[3]
        for level in (2, 1, 0):  # top-down: upsample, add the lateral, smooth
            if level == 0 and self.reduce is not None:
                top = self.reduce(top)  # to the stride-4 width, before the upsampling
            top = F.interpolate(top, size=feats[level].shape[-2:], mode="nearest") + feats[level]
            top = self.smooth[level](top)
            if level == 1:
                top8 = top  # the stride-8 neck, (N, neck, H/8, W/8)
        trunk = self.trunk(top)
        out = {name: head(trunk) for name, head in self.heads.items()}
        if self.hm_context is not None:
            out["hm"] = out["hm"] + self.hm_context(trunk)
        if self.id8 is not None:
            # a constant factor, not trunk's size: a Shape of the trunk would pull it into the
            # float id path when quantizing (export.quantize.head_nodes)
            out["id"] = out["id"] + F.interpolate(self.id8(top8), scale_factor=2.0, mode="nearest")
        if self.hm8 is not None:
            out["hm"] = out["hm"] + F.interpolate(self.hm8(top8), scale_factor=2.0, mode="nearest")
        return out


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


class JdeSpec(NamedTuple):
    """One JDE architecture: :class:`JDESmall`'s constructor arguments after the class count."""

    widths: tuple[int, int, int, int, int]  # backbone channels at strides 2..32
    neck: int  # neck channels
    hm_hidden: int = 0  # hm class-context channels (0: none)
    fine: bool = False  # the stride-2 skip
    neck4: int = 0  # stride-4 channels (0: the neck's)
    id8: bool = False  # the id head also reads the stride-8 neck
    hm8: int = 0  # stride-8 hm class-context channels (0: none)


# jde-small was amot-synth-s through stage 8, jde-small-hc stage 9, jde-small-hcf since stage 10
_SMALL = (16, 32, 64, 128, 192)
ARCHS: dict[str, JdeSpec] = {
    "jde-small": JdeSpec(_SMALL, 64),
    "jde-small-hc": JdeSpec(_SMALL, 64, 32),
    "jde-small-hcf": JdeSpec(_SMALL, 64, 32, True),
    "jde-small-thin": JdeSpec(_SMALL, 64, 32, True, 32),
    "jde-small-thin-id8": JdeSpec(_SMALL, 64, 32, True, 32, True),
    "jde-small-thin-id8-hc8": JdeSpec(_SMALL, 64, 32, True, 32, True, 32),
    "jde-medium": JdeSpec((24, 48, 96, 192, 256), 96),
}


def build(arch: str, num_classes: int, reid_dim: int = 128) -> JDESmall:
    spec = ARCHS[arch]
    return JDESmall(num_classes, reid_dim, spec.widths, spec.neck, spec.hm_hidden, spec.fine, spec.neck4, spec.id8,
                    spec.hm8)


def _module_path(conv_output: str) -> str:
    """'/model/s4/s4.1/a/a.0/Conv_output_0' -> 's4.1.a.0' (torch's ONNX scope names)."""
    parts: list[str] = []
    prev = ""
    for comp in conv_output.strip("/").split("/")[1:-1]:
        parts.append(comp[len(prev) + 1:] if prev and comp.startswith(prev + ".") else comp)
        prev = comp
    return ".".join(parts)


def load_folded_onnx(model: JDESmall, path: str) -> list[str]:
    """Load a contract ONNX export of this architecture (BatchNorm folded into the convs) into
    ``model``: each conv gets the folded weight x sqrt(1 + eps) and its BatchNorm becomes
    mean 0, var 1, gamma 1, beta = the folded bias, which reproduces the ONNX exactly while
    the BatchNorm statistics stay frozen (train with :func:`freeze_batchnorm`).
    A ``hm_context`` or ``hm8`` branch, ``fine`` skip or ``id8`` conv the file lacks keeps its initialisation
    (zero output).
    Returns the head names whose shapes differ from ``model`` (left as initialised)."""
    import onnx
    import torch
    from onnx import numpy_helper

    graph = onnx.load(path).graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    for node in (n for n in graph.node if n.op_type == "Identity" and n.input[0] in inits):
        inits[node.output[0]] = inits[node.input[0]]  # equal tensors (zero biases) are shared
    modules = dict(model.named_modules())
    skipped: list[str] = []
    with torch.no_grad():
        for node in (n for n in graph.node if n.op_type == "Conv"):
            wname = node.input[1]
            unfolded = wname.startswith(("model.heads.", "model.hm_context.", "model.fine.", "model.reduce.", "model.id8.",
                                        "model.hm8."))
            name = wname[len("model."):-len(".weight")] if unfolded else _module_path(node.output[0])
            w, b = inits[node.input[1]].copy(), inits[node.input[2]].copy()
            conv = modules.get(name)
            if unfolded:
                if not name.startswith("heads.") and (conv is None or tuple(conv.weight.shape) != w.shape):
                    what = {"hm_context": "hm context", "fine": "stride-2 skip",
                            "id8": "stride-8 id", "hm8": "stride-8 hm context"}.get(name.split(".")[0], "stride-4")
                    raise ValueError(f"{path}: its {what} conv {name} {w.shape} does not fit this architecture")
                if conv is None or tuple(conv.weight.shape) != w.shape:
                    skipped.append(name.split(".")[1])
                    continue
                conv.weight.copy_(torch.from_numpy(w))
                conv.bias.copy_(torch.from_numpy(b))
                continue
            parent, idx = name.rsplit(".", 1)
            bn = modules[f"{parent}.{int(idx) + 1}"]
            if conv is None or tuple(conv.weight.shape) != w.shape:
                raise ValueError(f"{path}: conv {name} {w.shape} does not fit this architecture")
            conv.weight.copy_(torch.from_numpy(w) * (1 + bn.eps) ** 0.5)
            bn.running_mean.zero_(), bn.running_var.fill_(1.0), bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(b))
    return skipped


def freeze_batchnorm(model: nn.Module) -> None:
    """Put every BatchNorm in eval mode (statistics fixed; its affine parameters still learn)."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
