"""Building blocks: conv+BN, BasicBlock, batch norms that survive a single value per channel, and
convolutions whose bf16 weight gradient stays finite on tiny maps.

Module layout (and so state-dict keys) follows the PSMNet family the authors' code derives from:
``convbn`` is ``Sequential(Conv, BatchNorm)`` (keys ``.0.weight``, ``.1.weight`` ...), a BasicBlock
holds ``conv1 = Sequential(convbn, ReLU)``, ``conv2 = convbn`` and an optional ``downsample``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _single_value_per_channel(x: torch.Tensor) -> bool:
    return x.numel() // max(1, x.shape[1]) <= 1


class SafeBatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` that, in training, falls back to its running statistics (without updating
    them) when a channel holds a single value (batch 1 on a 1x1 map), where batch statistics are
    undefined and torch raises. Identical to ``nn.BatchNorm2d`` in every other case; same state dict."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and self.track_running_stats and _single_value_per_channel(x):
            return F.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias,
                                False, 0.0, self.eps)
        return super().forward(x)


class SafeBatchNorm3d(nn.BatchNorm3d):
    """3D counterpart of :class:`SafeBatchNorm2d` (the 1/32 encoder level can be 1x1x1 on tiny inputs)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and self.track_running_stats and _single_value_per_channel(x):
            return F.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias,
                                False, 0.0, self.eps)
        return super().forward(x)


def _bf16_backward_on_a_tiny_map(x: torch.Tensor, kernel: tuple[int, ...]) -> bool:
    """True under CPU bfloat16 autocast with gradients on, for an input map smaller than the kernel in
    some dimension. There torch 2.13's oneDNN bf16 weight gradient is NaN in many draws on CPUs with
    avx512_bf16 (measured on 3-D and 2-D, plain and transposed convolutions: e.g. a 5x5x5 stride-2
    ``ConvTranspose3d`` on a 2-deep cost volume; DEVELOPERS.md, "Conventions")."""
    return (x.device.type == "cpu" and torch.is_grad_enabled() and torch.is_autocast_enabled("cpu")
            and torch.get_autocast_dtype("cpu") == torch.bfloat16 and min(x.shape[2:]) < max(kernel))


class _TinyMapsInFloat32:
    """Mixin for convolution modules: such inputs (:func:`_bf16_backward_on_a_tiny_map`) are convolved
    in float32 and the result given back in bfloat16, as autocast would. A few kilobytes of work; the
    same module, parameters and state dict otherwise."""

    kernel_size: tuple[int, ...]

    def forward(self, x: torch.Tensor, *args: object) -> torch.Tensor:
        if _bf16_backward_on_a_tiny_map(x, self.kernel_size):
            with torch.autocast("cpu", enabled=False):
                return super().forward(x.float(), *args).to(torch.bfloat16)  # type: ignore[misc]
        return super().forward(x, *args)  # type: ignore[misc]


class SafeConv2d(_TinyMapsInFloat32, nn.Conv2d):
    """``nn.Conv2d`` with :class:`_TinyMapsInFloat32`."""


class SafeConv3d(_TinyMapsInFloat32, nn.Conv3d):
    """``nn.Conv3d`` with :class:`_TinyMapsInFloat32`."""


class SafeConvTranspose3d(_TinyMapsInFloat32, nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` with :class:`_TinyMapsInFloat32`."""


def convbn(cin: int, cout: int, kernel: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """Bias-free Conv2d + BN; padding = dilation for 3x3 (0 for 1x1). Keys ``0.weight``, ``1.*``."""
    pad = 0 if kernel == 1 else dilation * (kernel // 2)
    return nn.Sequential(
        SafeConv2d(cin, cout, kernel, stride=stride, padding=pad, dilation=dilation, bias=False),
        SafeBatchNorm2d(cout),
    )


def convbn_relu(cin: int, cout: int, kernel: int = 3, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """``Sequential(convbn, ReLU)``: keys ``0.0.weight`` (conv), ``0.1.*`` (BN)."""
    return nn.Sequential(convbn(cin, cout, kernel, stride, dilation), nn.ReLU(inplace=True))


def convbn_3d(cin: int, cout: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """Bias-free Conv3d (padding kernel//2) + BN3d. Keys ``0.weight``, ``1.*``."""
    return nn.Sequential(
        SafeConv3d(cin, cout, kernel, stride=stride, padding=kernel // 2, bias=False),
        SafeBatchNorm3d(cout),
    )


def deconvbn_3d(cin: int, cout: int, kernel: int) -> nn.Sequential:
    """ConvTranspose3d (stride 2, padding kernel//2, output_padding 1, no bias) + BN3d: doubles D, H, W.

    Keys ``0.weight`` (shape cin x cout x k x k x k), ``1.*``. No ReLU follows (as in the authors' code).
    """
    return nn.Sequential(
        SafeConvTranspose3d(cin, cout, kernel, stride=2, padding=kernel // 2, output_padding=1, bias=False),
        SafeBatchNorm3d(cout),
    )


class BasicBlock(nn.Module):
    """ResNet basic block: convbn-ReLU, convbn, + shortcut; **no ReLU after the addition** (PSMNet).

    Shapes: B x cin x H x W -> B x cout x H/stride x W/stride.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = convbn_relu(cin, cout, 3, stride)
        self.conv2 = convbn(cout, cout, 3, 1)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = convbn(cin, cout, 1, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        shortcut = x if self.downsample is None else self.downsample(x)
        return out + shortcut


def make_stage(cin: int, cout: int, blocks: int, stride: int) -> nn.Sequential:
    """``blocks`` BasicBlocks, the first strided (keys ``0.conv1...``, ``0.downsample...``, ``1...``)."""
    layers = [BasicBlock(cin, cout, stride)]
    layers += [BasicBlock(cout, cout, 1) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)
