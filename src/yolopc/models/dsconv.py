"""Dynamic Snake Convolution (DSConv) for slender, curved shapes such as tea buds and leaves.

Qi et al., "Dynamic Snake Convolution based on Topological Geometric Constraints for Tubular
Structure Segmentation", ICCV 2023; YOLO-PC uses it in its backbone (section 2.3.2, Eq. 4-9).

A snake kernel is a line of K points (K odd). For ``morph="x"`` the points sit at x offsets
``-K//2 .. K//2`` from the output pixel and each point's y position is that of its neighbour
towards the centre plus a learned step in ``[-1, 1]`` (tanh) times ``extend_scope`` (Eq. 5):
the centre stays put and the steps are summed from the centre outwards, so the kernel bends
like a snake but stays connected. ``morph="y"`` is the transpose (Eq. 6). The input is sampled
bilinearly at the K points of every pixel and the K samples are weighed by a (1, K) or (K, 1)
kernel. Along the line the points sit on whole pixels, so each bilinear sample is a linear
interpolation between two pixels of one column (x) or row (y).

``DSConv`` runs a plain ``Conv``, an x-snake and a y-snake side by side and fuses their
concatenation with a 1x1 ``Conv``. All convolutions are ``Conv`` (Conv2d + BatchNorm + SiLU), so
``fuse_modules`` folds every BatchNorm; the reference uses GroupNorm, which cannot be folded.

Coordinates: pixel (row i, column j) has its centre at (x, y) = (j, i); samples that fall
outside the image read zeros.

Cost of ``DSConv(c1, c2, k, kernel_size=K)``: ``(k*k + 2*K)*c1*c2 + 3*c2**2 + 36*K*c1 + 8*K +
8*c2`` parameters (k=3, K=9: ~``27*c1*c2 + 3*c2**2`` vs ``9*c1*c2`` for a 3x3 Conv, ~3.3x for
c1 = c2) and per output pixel as many multiply-adds, less the norm terms, plus the bilinear
sampling of ``2*K*c1`` values, which FLOP counters do not see.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from yolopc.models.common import Conv

Morph = Literal["x", "y"]


def accumulate_offsets(steps: torch.Tensor) -> torch.Tensor:
    """Per-point steps -> displacement of each kernel point from the straight line (Eq. 5-6).

    steps: ``(B, K, H, W)``, K odd, one step per kernel point in line order. Returns
    ``(B, K, H, W)``: 0 for the centre point c, and for point ``c + d`` (or ``c - d``) the sum of
    the steps of points ``c + 1 .. c + d`` (or ``c - 1 .. c - d``). The centre's step is unused.
    """
    c = steps.shape[1] // 2
    before = steps[:, :c].flip(1).cumsum(1).flip(1)
    after = steps[:, c + 1 :].cumsum(1)
    return torch.cat((before, torch.zeros_like(steps[:, c : c + 1]), after), dim=1)


class _RowLerp(torch.autograd.Function):
    """``(1 - frac) * table[index] + frac * table[index + step]``, row by row.

    table: ``(N, C)``; index: ``(M,)`` rows; step: rows between the two taps; frac: ``(M, 1)``.
    Returns ``(M, C)``. The same value and gradients as ``index_select`` + ``lerp``, written so
    that forward and backward allocate one ``(M, C)`` buffer each (``embedding_bag`` sums the
    two weighted rows; the backward reads them again rather than keeping them) where autograd
    through ``index_select`` + ``lerp`` allocates three and four: on the CPU, a fresh buffer of
    this size costs about as much as the arithmetic on it.
    """

    @staticmethod
    def forward(
        ctx: Any, table: torch.Tensor, index: torch.Tensor, step: int, frac: torch.Tensor
    ) -> torch.Tensor:
        ctx.save_for_backward(table, index, frac)
        ctx.step = step
        taps = torch.stack((index, index + step), dim=1)
        weights = torch.cat((1 - frac, frac), dim=1)
        return F.embedding_bag(taps, table, mode="sum", per_sample_weights=weights)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, None, None, Any]:
        table, index, frac = ctx.saved_tensors
        bottom_index = index + ctx.step
        buffer = torch.empty_like(grad)  # the one (M, C) buffer, reused throughout
        grad_frac = grad_table = None
        if ctx.needs_input_grad[3]:  # sum over C of grad * (bottom - top)
            grad_frac = torch.index_select(table, 0, bottom_index, out=buffer).mul_(grad).sum(
                -1, keepdim=True
            )
            torch.index_select(table, 0, index, out=buffer)
            grad_frac -= buffer.mul_(grad).sum(-1, keepdim=True)
        if ctx.needs_input_grad[0]:
            grad_bottom = torch.mul(grad, frac, out=buffer)
            grad_table = torch.zeros_like(table).index_add_(0, bottom_index, grad_bottom)
            grad_table.index_add_(0, index, torch.sub(grad, grad_bottom, out=buffer))
        return grad_table, None, None, grad_frac


def snake_sample(
    x: torch.Tensor, steps: torch.Tensor, morph: Morph, extend_scope: float = 1.0
) -> torch.Tensor:
    """Bilinear samples of ``x`` at the snake kernel points, zeros outside the image.

    x: ``(B, C, H, W)``; steps: ``(B, K, H, W)`` across the kernel line (y steps for morph "x",
    x steps for "y"). Returns ``(B, H, W, K, C)``: entry ``[b, i, j, k]`` holds the C channels
    at point k of pixel (i, j), in the dtype of ``x``. Sampling runs in at least float32:
    half-precision coordinates are off by pixels on wide maps.

    Point k of a morph "x" kernel sits at the integer column ``j + k - K//2`` and at the row
    ``i + displacement``, so only the row needs interpolating: the sample is a linear
    interpolation between rows ``floor(row)`` and ``floor(row) + 1`` of that column, the same
    value as ``grid_sample(bilinear, zeros, align_corners=False)``. Morph "y" swaps rows and
    columns. The input, zero-padded and laid out channels last, is a table of pixels from which
    the two rows are read; the gradient reaches the steps through the fractional part of the row.
    """
    b, c, h, w = x.shape
    k = steps.shape[1]
    dtype = torch.promote_types(x.dtype, torch.float32)
    # "across" is the axis the points move along, "line" the axis the K points are spread over
    if morph == "x":
        plane, across_len, line_len = x.permute(0, 2, 3, 1), h, w  # (B, H, W, C)
    else:
        plane, across_len, line_len = x.permute(0, 3, 2, 1), w, h  # (B, W, H, C)
    padded_len = line_len + k - 1
    # 2 zero rows (columns) on each side across, K//2 along: (B, A + 4, L + K - 1, C) as a table
    table = F.pad(plane.to(dtype), (0, 0, k // 2, k // 2, 2, 2)).view(-1, c)

    disp = extend_scope * accumulate_offsets(steps.to(dtype)).permute(0, 2, 3, 1).contiguous()
    rows = torch.arange(h, device=x.device).view(1, h, 1, 1)
    cols = torch.arange(w, device=x.device).view(1, 1, w, 1)
    points = torch.arange(k, device=x.device)  # column (or row) j + k - K//2, padded by K//2
    across, line = (rows + disp, cols + points) if morph == "x" else (cols + disp, rows + points)
    low = across.floor()
    frac = (across - low).view(-1, 1)  # (B*H*W*K, 1)
    # taps low and low + 1 are padded rows low + 2 and low + 3; outside [-2, A] both taps are
    # zero, so clamping keeps reading zeros
    padded_low = low.clamp(-2, across_len).long() + 2
    batch = torch.arange(b, device=x.device).view(b, 1, 1, 1) * (across_len + 4)
    index = ((batch + padded_low) * padded_len + line).view(-1)  # (B*H*W*K,)
    if torch.onnx.is_in_onnx_export():  # embedding_bag exports as a Loop: two Gathers instead
        top = table.index_select(0, index)
        samples = top + frac * (table.index_select(0, index + padded_len) - top)
    else:
        samples = _RowLerp.apply(table, index, padded_len, frac)
    return samples.view(b, h, w, k, c).to(x.dtype)


class SnakeConv(nn.Module):
    """One snake branch: ``(B, c1, H, W) -> (B, c2, H, W)``.

    ``offset`` (3x3 Conv + BatchNorm, then tanh) predicts y steps (first K channels) and x steps
    (last K) per pixel, as in the authors' code; morph "x" uses the y steps, morph "y" the x steps.
    ``conv`` (Conv + BatchNorm + SiLU) holds the K learned weights per channel pair as a (1, K)
    or (K, 1) kernel; it weighs the ``(B, H, W, K, c1)`` samples as a 1x1 convolution over
    ``K*c1`` channels.

    The offset BatchNorm's scale starts at zero, as deformable convolutions start their offsets
    at zero: the kernel starts as a straight line and bends as the scale learns. With a random
    start, the offset path sends back to the input the feature map's spatial derivative summed
    over all ``c1`` channels: at initialisation one DSConv block multiplied the gradient norm
    by about 2.5 on its way to the input (a plain Conv block: 1.15, GhostConv 1.25), so the
    five snake blocks of ``yolo-pc-n`` made the stem's gradient ~100x that of ``ghost-ela-n``.
    Zero-started, a block's gain is 1.35.
    """

    def __init__(
        self,
        c1: int,
        c2: int,
        kernel_size: int = 9,
        morph: Morph = "x",
        extend_scope: float = 1.0,
    ) -> None:
        super().__init__()
        if morph not in ("x", "y"):
            raise ValueError(f"morph must be 'x' or 'y', got {morph!r}")
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd and positive, got {kernel_size}")
        self.morph: Morph = morph
        self.kernel_size = kernel_size
        self.extend_scope = extend_scope
        self.offset = Conv(c1, 2 * kernel_size, 3, act=False)
        nn.init.zeros_(self.offset.bn.weight)  # start straight: see the class docstring
        line = (1, kernel_size) if morph == "x" else (kernel_size, 1)
        self.conv = Conv(c1, c2, line, line, p=0)

    def steps(self, x: torch.Tensor) -> torch.Tensor:
        """The steps this morph uses, in ``[-1, 1]``: ``(B, c1, H, W) -> (B, K, H, W)``.

        While the offset BatchNorm trains, all 2K channels go through it so that it keeps the
        statistics of every channel; otherwise only the K channels this morph reads are computed.
        """
        k = self.kernel_size
        used = slice(0, k) if self.morph == "x" else slice(k, 2 * k)
        conv, bn = self.offset.conv, self.offset.bn
        if bn.training:
            return torch.tanh(self.offset(x)[:, used])
        bias = None if conv.bias is None else conv.bias[used]
        y = F.conv2d(x, conv.weight[used], bias, conv.stride, conv.padding)
        if isinstance(bn, nn.BatchNorm2d):
            y = F.batch_norm(
                y, bn.running_mean[used], bn.running_var[used], bn.weight[used], bn.bias[used],
                eps=bn.eps,
            )
        return torch.tanh(y)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: ``(B, c1, H, W)`` -> ``(B, c2, H, W)``."""
        samples = snake_sample(x, self.steps(x), self.morph, self.extend_scope)  # (B, H, W, K, c1)
        b, h, w = samples.shape[:3]
        # the K*c1 samples of a pixel as the channels of a 1x1 convolution, channels last
        stacked = samples.view(b, h, w, -1).permute(0, 3, 1, 2)  # (B, K*c1, H, W)
        conv = self.conv.conv  # weight (c2, c1, 1, K) or (c2, c1, K, 1)
        c2 = conv.out_channels
        weight = conv.weight.view(c2, -1, self.kernel_size).transpose(1, 2).reshape(c2, -1, 1, 1)
        y = F.conv2d(stacked, weight, conv.bias).contiguous()  # NCHW like every other block
        return self.conv.act(self.conv.bn(y))


class DSConv(nn.Module):
    """Plain, x-snake and y-snake branches fused by a 1x1 Conv: ``(B, c1, H, W) -> (B, c2, H, W)``.

    Takes ``Conv``'s ``(c1, c2, k, s)`` so it can replace a stride-1 conv; ``k`` is the plain
    branch's kernel. Only ``s=1`` is supported: downsample with a strided ``Conv`` instead.
    """

    def __init__(
        self,
        c1: int,
        c2: int,
        k: int = 3,
        s: int = 1,
        kernel_size: int = 9,
        extend_scope: float = 1.0,
    ) -> None:
        super().__init__()
        if s != 1:
            raise ValueError(f"DSConv supports stride 1 only, got s={s}; use a strided Conv")
        self.conv = Conv(c1, c2, k)
        self.snake_x = SnakeConv(c1, c2, kernel_size, "x", extend_scope)
        self.snake_y = SnakeConv(c1, c2, kernel_size, "y", extend_scope)
        self.merge = Conv(3 * c2, c2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: ``(B, c1, H, W)`` -> ``(B, c2, H, W)``."""
        return self.merge(torch.cat((self.conv(x), self.snake_x(x), self.snake_y(x)), dim=1))
