"""Modulated deformable convolution (DCNv2) in pure torch, exportable as ONNX ``DeformConv``.

Layout conventions (checked against the DCNv2 kernels used by FairMOT, ONNX's reference
implementation of ``DeformConv`` and onnxruntime's CPU kernel — all three agree):

- ``offset``: [N, offset_group * 2 * kH * kW, oH, oW]; for offset group ``g`` and kernel
  position ``k = ky * kW + kx``, channel ``g*2*kH*kW + 2*k`` is the y (row) displacement and
  ``+ 1`` the x (column) displacement, in input pixels.
- ``mask``: [N, offset_group * kH * kW, oH, oW], channel ``g*kH*kW + k``, already in [0, 1].
- Sampling is bilinear; corners outside the input contribute zero (so a point at or beyond
  one pixel outside the border samples 0).

FairMOT's ``DCN`` module predicts ``3 * kH * kW`` channels per offset group with one plain
conv (``conv_offset_mask``), splits them into thirds ``o1, o2, m``, uses
``offset = cat(o1, o2)`` and ``mask = sigmoid(m)``. :class:`DCN` reproduces that, with the
same parameter names (``weight``, ``bias``, ``conv_offset_mask.*``) so published
checkpoints load unchanged.
"""
from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _pair(v: int | tuple[int, int]) -> tuple[int, int]:
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


def deform_conv2d_reference(x: Tensor, offset: Tensor, mask: Tensor, weight: Tensor,
                            bias: Tensor | None, stride: tuple[int, int],
                            padding: tuple[int, int], dilation: tuple[int, int],
                            offset_group: int = 1) -> Tensor:
    """Pure-torch modulated deformable convolution.

    Args:
        x: [N, C, H, W] input.
        offset: [N, G*2*kH*kW, oH, oW] (y, x) displacements in pixels (layout: module doc).
        mask: [N, G*kH*kW, oH, oW] modulation in [0, 1].
        weight: [O, C, kH, kW] (convolution groups are not supported).
        bias: [O] or None.
        stride, padding, dilation: (y, x) pairs.
        offset_group: G; C must be divisible by G.

    Returns:
        [N, O, oH, oW].
    """
    n, c, h, w = x.shape
    o, cw, kh, kw = weight.shape
    if cw != c:
        raise ValueError(f"weight expects {cw} input channels, input has {c} (groups unsupported)")
    oh, ow = offset.shape[-2:]
    g, k = offset_group, kh * kw
    dtype, device = x.dtype, x.device

    # Base sampling positions (pixels) of every kernel tap at every output location.
    ys = torch.arange(oh, dtype=dtype, device=device) * stride[0] - padding[0]
    xs = torch.arange(ow, dtype=dtype, device=device) * stride[1] - padding[1]
    ky = (torch.arange(kh, dtype=dtype, device=device) * dilation[0]).repeat_interleave(kw)
    kx = (torch.arange(kw, dtype=dtype, device=device) * dilation[1]).repeat(kh)
    base_y = ky.view(k, 1, 1) + ys.view(1, oh, 1)  # [k, oH, 1]
    base_x = kx.view(k, 1, 1) + xs.view(1, 1, ow)  # [k, 1, oW]

    off = offset.reshape(n, g, k, 2, oh, ow)
    py = base_y + off[:, :, :, 0]  # [N, G, k, oH, oW]
    px = base_x + off[:, :, :, 1]
    # Normalise for grid_sample(align_corners=False): pixel p -> (2p + 1) / size - 1.
    grid = torch.stack(((2 * px + 1) / w - 1, (2 * py + 1) / h - 1), dim=-1)
    grid = grid.reshape(n * g, k * oh, ow, 2)
    xg = x.reshape(n * g, c // g, h, w)
    cols = F.grid_sample(xg, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    cols = cols.reshape(n, g, c // g, k, oh, ow) * mask.reshape(n, g, 1, k, oh, ow)
    cols = cols.reshape(n, c * k, oh * ow)  # channel-major then tap, like weight.view(O, C*k)
    out = torch.matmul(weight.reshape(o, c * k), cols).reshape(n, o, oh, ow)
    if bias is not None:
        out = out + bias.view(1, o, 1, 1)
    return out


class _DeformConvFn(torch.autograd.Function):
    """Autograd function whose ONNX symbolic is the standard ``DeformConv`` (opset >= 19)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, weight: Tensor, offset: Tensor, bias: Tensor,
                mask: Tensor, stride: tuple[int, int], padding: tuple[int, int],
                dilation: tuple[int, int], offset_group: int) -> Tensor:
        # Only reached while tracing for export: the value is replaced by the ONNX node, so
        # a correctly shaped placeholder keeps the traced sub-graph trivial.
        del ctx, bias, mask, stride, padding, dilation, offset_group
        return x.new_zeros(x.shape[0], weight.shape[0], offset.shape[2], offset.shape[3])

    @staticmethod
    def symbolic(g: Any, x: Any, weight: Any, offset: Any, bias: Any, mask: Any,
                 stride: tuple[int, int], padding: tuple[int, int],
                 dilation: tuple[int, int], offset_group: int) -> Any:
        sizes = weight.type().sizes()
        kernel = [int(v) for v in sizes[2:]] if sizes else None
        attrs: dict[str, Any] = {"kernel_shape_i": kernel} if kernel else {}
        return g.op("DeformConv", x, weight, offset, bias, mask,
                    dilations_i=list(dilation), group_i=1, offset_group_i=int(offset_group),
                    **attrs,
                    pads_i=[padding[0], padding[1], padding[0], padding[1]],
                    strides_i=list(stride))


def deform_conv2d(x: Tensor, offset: Tensor, mask: Tensor, weight: Tensor, bias: Tensor,
                  stride: tuple[int, int] = (1, 1), padding: tuple[int, int] = (0, 0),
                  dilation: tuple[int, int] = (1, 1), offset_group: int = 1) -> Tensor:
    """Modulated deformable conv; shapes as :func:`deform_conv2d_reference`.

    Under ONNX export this becomes one ``DeformConv`` node; in eager mode and training it is
    differentiable through the pure-torch implementation.
    """
    if torch.onnx.is_in_onnx_export():
        return _DeformConvFn.apply(x, weight, offset, bias, mask, stride, padding, dilation,
                                   offset_group)
    return deform_conv2d_reference(x, offset, mask, weight, bias, stride, padding, dilation,
                                   offset_group)


class DCN(nn.Module):
    """FairMOT's ``DCN`` (DCNv2 with its own offset/mask predictor).

    Parameters: ``weight`` [O, C, kH, kW], ``bias`` [O], ``conv_offset_mask`` a conv
    C -> G*3*kH*kW (zero-initialised, so a fresh module starts as a plain convolution).
    Input [N, C, H, W] -> output [N, O, oH, oW].
    """

    def __init__(self, in_channels: int, out_channels: int,
                 kernel_size: int | tuple[int, int] = 3, stride: int | tuple[int, int] = 1,
                 padding: int | tuple[int, int] = 1, dilation: int | tuple[int, int] = 1,
                 deformable_groups: int = 1) -> None:
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size = _pair(kernel_size)
        self.stride, self.padding, self.dilation = _pair(stride), _pair(padding), _pair(dilation)
        self.deformable_groups = deformable_groups
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, *self.kernel_size))
        self.bias = nn.Parameter(torch.empty(out_channels))
        taps = self.kernel_size[0] * self.kernel_size[1]
        self.conv_offset_mask = nn.Conv2d(in_channels, deformable_groups * 3 * taps,
                                          kernel_size=self.kernel_size, stride=self.stride,
                                          padding=self.padding, dilation=self.dilation,
                                          bias=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """DCNv2's init: uniform(±1/sqrt(C*kH*kW)) weights, zero bias, zero offset/mask conv."""
        stdv = 1.0 / math.sqrt(self.in_channels * self.kernel_size[0] * self.kernel_size[1])
        nn.init.uniform_(self.weight, -stdv, stdv)
        nn.init.zeros_(self.bias)
        nn.init.zeros_(self.conv_offset_mask.weight)
        nn.init.zeros_(self.conv_offset_mask.bias)

    def offset_mask(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """[N, C, H, W] -> (offset [N, G*2*k, oH, oW], mask [N, G*k, oH, oW])."""
        o1, o2, m = torch.chunk(self.conv_offset_mask(x), 3, dim=1)
        return torch.cat((o1, o2), dim=1), torch.sigmoid(m)

    def forward(self, x: Tensor) -> Tensor:
        offset, mask = self.offset_mask(x)
        return deform_conv2d(x, offset, mask, self.weight, self.bias, self.stride,
                             self.padding, self.dilation, self.deformable_groups)
