"""Ghost convolution (Han et al., "GhostNet: More Features from Cheap Operations", CVPR 2020).

YOLO-PC replaces most of YOLOv7's CBS blocks (``Conv``) with ``GhostConv``; ``conv_factory``
lets a model builder make that switch with one flag.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
from torch import nn

from yolopc.models.common import Conv


class GhostConv(nn.Module):
    """A drop-in for ``Conv(c1, c2, k, s, p, g, act)``: ``(B, c1, H, W) -> (B, c2, H / s, W / s)``.

    A primary ``Conv`` makes a few intrinsic maps; a cheap depthwise ``Conv`` (kernel
    ``cheap_kernel``, stride 1) makes ``ratio - 1`` ghost maps from each of them; the two sets
    are concatenated. Weights and FLOPs (the paper's Eq. 1-3, n = c2, c = c1 / g, s = ratio,
    d = cheap_kernel, FLOPs = weights x h'w'): Conv n*c*k^2, GhostConv (n/s)*c*k^2 +
    (s-1)*(n/s)*d^2, about s times fewer (exactly s*c*k^2 / (c*k^2 + (s-1)*d^2)).

    When ``c2`` is not a multiple of ``ratio``, the ``c2 % ratio`` remaining channels are extra
    intrinsic maps without ghosts: the primary conv makes ``c2 - (ratio - 1) * (c2 // ratio)``
    maps, the cheap conv reads the first ``c2 // ratio`` of them. The output has exactly ``c2``
    channels and every weight is used. With BatchNorm (2 parameters a channel) the count is
    ``(c2 - (s-1)*(c2//s))*c*k^2 + (s-1)*(c2//s)*d^2 + 2*c2``.

    Args:
        c1, c2: input and output channels; ``c2 >= ratio``.
        k, s, p, g: kernel, stride, padding (``None``: same) and groups of the primary conv.
        act: SiLU after both convs (else identity).
        ratio: output maps per intrinsic map (GhostNet's s).
        cheap_kernel: kernel of the depthwise cheap operation (GhostNet's d), odd.
    """

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, p: int | None = None,
                 g: int = 1, act: bool = True, *, ratio: int = 2, cheap_kernel: int = 5) -> None:
        super().__init__()
        if ratio < 2 or c2 < ratio:
            raise ValueError(f"need ratio >= 2 and c2 >= ratio, got ratio={ratio}, c2={c2}")
        self.sources = c2 // ratio
        ghosts = (ratio - 1) * self.sources
        self.primary = Conv(c1, c2 - ghosts, k, s, p, g, act)
        self.cheap = Conv(self.sources, ghosts, cheap_kernel, 1, g=self.sources, act=act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, c1, H, W) -> (B, c2, H / s, W / s): intrinsic maps, then their ghosts."""
        intrinsic = self.primary(x)
        # an even c2 (ratio 2) has no extra maps: no slice, which ONNX Runtime's blocked
        # (NCHWc) layout would have to leave and re-enter for
        sources = intrinsic if intrinsic.shape[1] == self.sources else intrinsic[:, : self.sources]
        return torch.cat((intrinsic, self.cheap(sources)), 1)

    def fuse(self) -> None:
        """Fold the BatchNorm of both convs into them (inference only)."""
        self.primary.fuse()
        self.cheap.fuse()


def conv_factory(ghost: bool, cheap_kernel: int | None = None) -> Callable[..., nn.Module]:
    """The CBS block a model builder should use: ``GhostConv`` if ``ghost`` else ``Conv``;
    ``cheap_kernel`` sets the GhostConvs' cheap depthwise kernel (default: GhostConv's, 5).

    Both take ``(c1, c2, k=1, s=1, p=None, g=1, act=True)``.
    """
    if not ghost:
        return Conv
    return GhostConv if cheap_kernel is None else partial(GhostConv, cheap_kernel=cheap_kernel)
