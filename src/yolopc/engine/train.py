"""One training epoch: forward, loss, backward, gradient accumulation, clipping, step, EMA."""

from __future__ import annotations

import math
from collections.abc import Callable
from contextlib import nullcontext
from typing import Any

import torch
from torch import nn

from yolopc.progress import progress_bar


def autocast_for(device: torch.device, bf16: bool, amp: bool):
    """bf16 autocast on CPU when asked, fp16 AMP on CUDA when asked, else nothing."""
    if device.type == "cuda" and amp:
        return torch.autocast("cuda", dtype=torch.float16)
    if device.type == "cpu" and bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return nullcontext()


def move_batch(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    """Tensors of a loader batch moved to ``device`` (lists stay as they are)."""
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v
            for k, v in batch.items()}


def gradient_norms(groups: dict[str, list[torch.Tensor]]) -> dict[str, float]:
    """L2 norm of the current gradients of each named group of parameters."""
    norms = {}
    for name, params in groups.items():
        squares = [p.grad.detach().float().pow(2).sum() for p in params if p.grad is not None]
        norms[name] = float(torch.stack(squares).sum().sqrt()) if squares else 0.0
    return norms


def optimizer_step(model: nn.Module, optimizer: torch.optim.Optimizer,
                   scaler: torch.amp.GradScaler | None, clip_grad: float,
                   grad_groups: dict[str, list[torch.Tensor]] | None) -> dict[str, float]:
    """One optimiser step on the accumulated gradients, clipped to ``clip_grad`` (L2 norm);
    returns the pre-clipping norms: ``grad/total`` and ``grad/NAME`` per group."""
    if scaler is not None:
        scaler.unscale_(optimizer)
    norms = ({f"grad/{k}": v for k, v in gradient_norms(grad_groups).items()}
             if grad_groups else {})
    norms["grad/total"] = float(torch.nn.utils.clip_grad_norm_(model.parameters(), clip_grad))
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return norms


def _add(sums: dict[str, float], values: dict[str, Any]) -> None:
    for name, value in values.items():
        sums[name] = sums.get(name, 0.0) + float(value)


def train_one_epoch(
    model: nn.Module,
    criterion: Callable[[list[torch.Tensor], dict], tuple[torch.Tensor, dict]],
    loader: torch.utils.data.DataLoader,
    optimizer: torch.optim.Optimizer,
    device: torch.device,
    epoch: int,
    *,
    ema: Any = None,
    accumulate: int = 1,
    schedule: Callable[[int], int] | None = None,
    scaler: torch.amp.GradScaler | None = None,
    bf16: bool = False,
    amp: bool = True,
    clip_grad: float = 10.0,
    first_iteration: int = 0,
    grad_groups: dict[str, list[torch.Tensor]] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, float]:
    """Train ``model`` for one pass over ``loader``; returns the mean of each loss item.

    The optimiser steps once ``accumulate`` batches have been accumulated, and after the last
    batch. ``schedule(i)``, when given, is called with the global iteration index
    (``first_iteration`` plus the batch number) before each batch: it sets the learning rates
    and returns the accumulation for that iteration (warm-up ramps it). A batch whose loss is
    not finite is skipped (no backward, gradients dropped) and reported through ``log``.

    Besides the loss items (and ``loss``, their sum), the result holds ``skipped_batches``,
    ``grad/total``: the mean pre-clipping gradient norm of the steps, ``grad/NAME`` for each
    group of ``grad_groups`` (name -> parameters) and the means of the criterion's
    ``last_stats`` (e.g. positives per target per level), when it has them.
    The progress bar is drawn only when ``progress`` is true and the output is a terminal.
    """
    model.train()
    sums: dict[str, float] = {}
    step_sums: dict[str, float] = {}  # per optimiser step: gradient norms
    batch_sums: dict[str, float] = {}  # per batch: the criterion's statistics
    counted = skipped = steps = pending = 0
    optimizer.zero_grad(set_to_none=True)
    bar = progress_bar(loader, enabled=progress, desc=f"epoch {epoch}", unit="batch",
                       dynamic_ncols=True)
    for i, batch in enumerate(bar):
        iteration = first_iteration + i
        if schedule is not None:
            accumulate = schedule(iteration)
        batch = move_batch(batch, device)
        images = batch["images"].contiguous(memory_format=torch.channels_last)
        with autocast_for(device, bf16, amp):
            outputs = model(images)
        loss, items = criterion([o.float() for o in outputs], batch)
        if not torch.isfinite(loss):
            skipped += 1
            pending = 0
            optimizer.zero_grad(set_to_none=True)
            log(f"epoch {epoch} batch {i}: loss is {loss.item()}; step skipped")
            continue
        if scaler is not None:
            scaler.scale(loss).backward()
        else:
            loss.backward()
        pending += 1
        if pending >= accumulate or i + 1 == len(loader):
            _add(step_sums, optimizer_step(model, optimizer, scaler, clip_grad, grad_groups))
            steps += 1
            pending = 0
            if ema is not None:
                ema.update(model)
        counted += 1
        _add(batch_sums, getattr(criterion, "last_stats", {}))
        _add(sums, {**items, "loss": sum(float(v) for v in items.values())})
        bar.set_postfix({name: f"{value / counted:.3f}" for name, value in sums.items()})
    means = {name: value / max(counted, 1) for name, value in sums.items()}
    means["skipped_batches"] = float(skipped)
    if counted == 0 and skipped:
        means = {name: math.nan for name in means} | {"skipped_batches": float(skipped)}
    # always in this order (losses, gradient norms, statistics): results.csv relies on it
    means.update({name: value / max(steps, 1) for name, value in step_sums.items()})
    means.update({name: value / max(counted, 1) for name, value in batch_sums.items()})
    return means
