"""Building blocks shared by the YOLOv7-w6-pose network and its YOLO-PC variants.

``Conv`` is YOLO's CBS (Conv2d + BatchNorm + SiLU); in training it runs BatchNorm and SiLU
as one step that keeps less for backward (:mod:`yolopc.models.bn_silu`). Every block here can
fold its BatchNorm into its convolution with ``fuse()`` for faster inference; fused and unfused
outputs agree.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from yolopc.models.bn_silu import batch_norm_silu, can_fuse


def autopad(k: int | tuple[int, int], p: int | tuple[int, int] | None = None
            ) -> int | tuple[int, int]:
    """'Same' padding for an odd kernel ``k`` unless ``p`` is given."""
    if p is not None:
        return p
    return k // 2 if isinstance(k, int) else (k[0] // 2, k[1] // 2)


def fuse_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A Conv2d (with bias) equal to ``bn(conv(x))`` in eval mode."""
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                      conv.padding, conv.dilation, conv.groups, bias=True).to(conv.weight)
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    fused.weight.data = conv.weight.data * scale.view(-1, 1, 1, 1)
    bias = conv.bias.data if conv.bias is not None else torch.zeros_like(bn.running_mean)
    fused.bias.data = (bias - bn.running_mean) * scale + bn.bias
    fused.weight.requires_grad_(False)
    fused.bias.requires_grad_(False)
    return fused


class Conv(nn.Module):
    """Conv2d (no bias) + BatchNorm2d + SiLU: ``(B, c1, H, W) -> (B, c2, H / s, W / s)``."""

    def __init__(self, c1: int, c2: int, k: int | tuple[int, int] = 1,
                 s: int | tuple[int, int] = 1, p: int | tuple[int, int] | None = None,
                 g: int = 1, act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, autopad(k, p), groups=g, bias=False)
        self.bn: nn.Module = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.03)
        self.act: nn.Module = nn.SiLU() if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        if can_fuse(self.bn, self.act, y):  # training: keeps y alone for backward
            return batch_norm_silu(y, self.bn)
        return self.act(self.bn(y))

    def fuse(self) -> None:
        """Fold the BatchNorm into the convolution (inference only)."""
        if isinstance(self.bn, nn.BatchNorm2d):
            self.conv = fuse_conv_bn(self.conv, self.bn)
            self.bn = nn.Identity()


class DWConv(Conv):
    """Depthwise Conv (groups = gcd(c1, c2)) + BatchNorm + SiLU."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, act: bool = True) -> None:
        super().__init__(c1, c2, k, s, g=math.gcd(c1, c2), act=act)


class ReOrg(nn.Module):
    """Space to depth: ``(B, C, H, W) -> (B, 4C, H/2, W/2)`` (YOLOv7's stem)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            [x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]], 1
        )


class DownC(nn.Module):
    """YOLOv7's downsampling: a strided 3x3 conv branch beside a max-pool + 1x1 branch.

    ``(B, c1, H, W) -> (B, c2, H/2, W/2)``, half the channels from each branch.
    """

    def __init__(self, c1: int, c2: int, conv: type[nn.Module] = Conv) -> None:
        super().__init__()
        c_ = c2 // 2
        self.cv1 = conv(c1, c_, 1, 1)
        self.cv2 = conv(c_, c_, 3, 2)
        self.pool = nn.MaxPool2d(2, 2)
        self.cv3 = conv(c1, c2 - c_, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat((self.cv2(self.cv1(x)), self.cv3(self.pool(x))), 1)


class Concat(nn.Module):
    """Concatenate a list of tensors along ``dim`` (channels by default)."""

    def __init__(self, dim: int = 1) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, xs: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(xs, self.dim)


class ImplicitAdd(nn.Module):
    """YOLOR's implicit knowledge added to the input: ``x + a``, ``a: (1, C, 1, 1)``."""

    def __init__(self, channels: int, std: float = 0.02) -> None:
        super().__init__()
        self.implicit = nn.Parameter(torch.zeros(1, channels, 1, 1))
        nn.init.normal_(self.implicit, std=std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.implicit + x


class ImplicitMul(nn.Module):
    """YOLOR's implicit knowledge multiplied with the input: ``x * m``, ``m: (1, C, 1, 1)``."""

    def __init__(self, channels: int, std: float = 0.02) -> None:
        super().__init__()
        self.implicit = nn.Parameter(torch.ones(1, channels, 1, 1))
        nn.init.normal_(self.implicit, mean=1.0, std=std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.implicit * x


def fuse_modules(model: nn.Module) -> nn.Module:
    """Call ``fuse()`` on every sub-module that has one (blocks fuse their own parts)."""
    for module in model.modules():
        if module is not model and hasattr(module, "fuse"):
            module.fuse()
    return model
