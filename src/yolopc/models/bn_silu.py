"""BatchNorm + SiLU for training that keeps one activation per conv block instead of two.

Autograd keeps, for every ``Conv`` block (conv -> BatchNorm -> SiLU), the BatchNorm's input
(for its own backward) and the BatchNorm's output (for SiLU's backward). The second one is a
per-channel affine function of the first, so :func:`batch_norm_silu` keeps only the first and
recomputes the second during the backward pass, one cheap elementwise pass. Outputs, gradients
and running statistics are those of ``silu(bn(y))`` (to float rounding): the same kernels do
the work. On the nano at 320 px, batch 16, this is about a quarter of the activations that a
training step keeps (docs/models.md, "Memory of a training step").
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


class _BatchNormSiLU(torch.autograd.Function):
    """``silu(batch_norm(y))`` in training mode; saves ``y`` and the batch statistics only."""

    @staticmethod
    def forward(ctx: Any, y: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                running_mean: torch.Tensor | None, running_var: torch.Tensor | None,
                momentum: float, eps: float) -> torch.Tensor:
        z, mean, invstd = torch.ops.aten.native_batch_norm(
            y, weight, bias, running_mean, running_var, True, momentum, eps)
        ctx.save_for_backward(y, weight, bias, mean, invstd)
        ctx.eps = eps
        return F.silu(z)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        y, weight, bias, mean, invstd = ctx.saved_tensors
        scale = weight * invstd  # z = y * scale + shift, per channel
        shift = bias - mean * scale
        shape = (1, -1) + (1,) * (y.dim() - 2)
        z = torch.addcmul(shift.view(shape), y, scale.view(shape))
        grad_z = torch.ops.aten.silu_backward(grad, z)
        del z
        mask = list(ctx.needs_input_grad[:3])  # grad of y, weight, bias
        grad_y, grad_weight, grad_bias = torch.ops.aten.native_batch_norm_backward(
            grad_z, y, weight, None, None, mean, invstd, True, ctx.eps, mask)
        return grad_y, grad_weight, grad_bias, None, None, None, None


def can_fuse(bn: nn.Module, act: nn.Module, y: torch.Tensor) -> bool:
    """Whether :func:`batch_norm_silu` can stand for ``act(bn(y))``: a plain ``BatchNorm2d``
    with affine weights in training mode (not ``SyncBatchNorm``), a ``SiLU``, gradients on,
    float32 on the CPU (the path the tests check; other devices keep the modules)."""
    return (type(bn) is nn.BatchNorm2d and type(act) is nn.SiLU and bn.training
            and bn.affine and bn.track_running_stats and torch.is_grad_enabled()
            and y.device.type == "cpu" and y.dtype == torch.float32
            and y.numel() > y.shape[1])  # one value per channel: leave bn to refuse it


def batch_norm_silu(y: torch.Tensor, bn: nn.BatchNorm2d) -> torch.Tensor:
    """``silu(bn(y))`` for a ``BatchNorm2d`` in training mode, keeping less for backward.

    y: (B, C, H, W), any memory format. Updates ``bn``'s running statistics and
    ``num_batches_tracked`` as ``bn(y)`` does (momentum, or the cumulative average when the
    momentum is None).
    """
    assert bn.num_batches_tracked is not None
    bn.num_batches_tracked.add_(1)
    momentum = bn.momentum
    if momentum is None:
        momentum = 1.0 / float(bn.num_batches_tracked)
    return _BatchNormSiLU.apply(y, bn.weight, bn.bias, bn.running_mean, bn.running_var,
                                momentum, bn.eps)
