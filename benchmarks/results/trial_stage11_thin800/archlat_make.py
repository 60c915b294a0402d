"""Random-weight int8 exports of candidate stride-4 designs, for a latency comparison only.

    python benchmarks/results/trial_stage11_thin800/archlat_make.py NAME WIDTH HEIGHT

NAME: jde-small | jde-small-hcf (the real architectures), n4-C[-notrunk][-noctx] (the stride-4
part at C channels, the top-down path projected at stride 8: what became jde-small-thin), p4-C
(the stride-4 fusion kept at 64 channels, smooth/trunk/heads at C). Writes
runs/archlat/NAME-WxH(-int8).onnx (git-ignored); time them with benchmarks/net_latency.py.
"""
import sys

import torch
from torch import nn
from torch.nn import functional as F

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.synth import render_frames
from export.jde_small import DEFAULT_CLASSES, JDESmall, build, conv_bn, count_parameters
from export.onnx_export import export_onnx
from export.quantize import quantize_int8


def heads(n: int) -> nn.ModuleDict:
    return nn.ModuleDict({"hm": nn.Conv2d(n, 5, 1), "wh": nn.Conv2d(n, 2, 1),
                          "reg": nn.Conv2d(n, 2, 1), "id": nn.Conv2d(n, 128, 1)})


class Narrow4(JDESmall):
    """The stride-4 part at n4 channels; the top-down path reduced 64 -> n4 at stride 8."""

    def __init__(self, n4: int, trunk: bool = True, ctx: bool = True) -> None:
        super().__init__(5, 128, hm_hidden=32, fine=True)
        self.reduce = conv_bn(64, n4, 1)
        self.lateral[0] = conv_bn(32, n4, 1)
        self.smooth[0] = conv_bn(n4, n4, 3)
        self.trunk = conv_bn(n4, n4, 3) if trunk else nn.Identity()
        self.heads = heads(n4)
        self.hm_context = nn.Sequential(nn.Conv2d(n4, 32, 3, 1, 1), nn.ReLU(), nn.Conv2d(32, 5, 1)) if ctx else None
        self.fine = nn.Conv2d(16, n4, 2, 2)

    def forward(self, x):
        c2, c4, c8, c16, c32 = self.encode(x)
        feats = [lat(c) for lat, c in zip(self.lateral, (c4, c8, c16, c32))]
        feats[0] = feats[0] + self.fine(c2)
        top = feats[3]
        for level in (2, 1):
            top = self.smooth[level](F.interpolate(top, size=feats[level].shape[-2:], mode="nearest") + feats[level])
        top = self.smooth[0](F.interpolate(self.reduce(top), size=feats[0].shape[-2:], mode="nearest") + feats[0])
        t = self.trunk(top)
        out = {n: h(t) for n, h in self.heads.items()}
        if self.hm_context is not None:
            out["hm"] = out["hm"] + self.hm_context(t)
        return out


class Pruned4(JDESmall):
    """The stride-4 fusion at 64; smooth 64 -> n4, trunk n4 -> n4, heads and context from n4."""

    def __init__(self, n4: int) -> None:
        super().__init__(5, 128, hm_hidden=32, fine=True)
        self.smooth[0] = conv_bn(64, n4, 3)
        self.trunk = conv_bn(n4, n4, 3)
        self.heads = heads(n4)
        self.hm_context = nn.Sequential(nn.Conv2d(n4, 32, 3, 1, 1), nn.ReLU(), nn.Conv2d(32, 5, 1))


def main() -> None:
    name, w, h = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    torch.manual_seed(0)
    if name in ("jde-small", "jde-small-hcf"):
        model = build(name, 5)
    elif name.startswith("p4-"):
        model = Pruned4(int(name.split("-")[1]))
    else:
        model = Narrow4(int(name.split("-")[1]), trunk="notrunk" not in name, ctx="noctx" not in name)
    for mod in model.modules():  # BatchNorm statistics as a trained network might have them
        if isinstance(mod, nn.BatchNorm2d):
            mod.running_var.uniform_(0.5, 2)
            mod.running_mean.normal_(0, 0.1)
    model.eval()
    out = f"runs/archlat/{name}-{w}x{h}.onnx"
    meta = ModelMeta(input_hw=(h, w), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="latency trial, random weights")
    export_onnx(model, out, meta)
    frames = [f for k, p in enumerate(("uav", "hard", "easy")) for f in render_frames(p, seed=7 + k, num_frames=4, stride=7)]
    quantize_int8(out, out.replace(".onnx", "-int8.onnx"), frames)
    print(name, count_parameters(model))


if __name__ == "__main__":
    main()
