"""Optimiser, parameter groups, learning-rate schedule and warm-up of the training loop.

``optimizer="auto"`` (the default) picks by the length of the run, as Ultralytics does: AdamW
with ``lr0 = AUTO_ADAMW_LR``, betas (0.9, 0.999) and no bias warm-up for runs of fewer than
``AUTO_SGD_STEPS`` optimiser steps, and YOLOv7's SGD (lr 0.01, Nesterov momentum 0.937) for
longer ones. A run with a time limit (``time_limit``, ``yolopc demo``) counts as short: its
``epochs`` is only a bound (name ``optimizer=SGD`` for a long one).
``optimizer=AdamW lr0=0.00167 momentum=0.9 warmup_bias_lr=0`` gives Ultralytics' own rule for
two classes (``0.002 * 5 / (4 + nc)``).

The rate decays from ``lr0`` to ``lr0 * lrf`` (linear or cosine) by epoch, also in a run with
a time limit, whose epoch count is re-estimated as it goes. Why these defaults:
docs/learning.md.

Warm-up (YOLOv5 / Ultralytics): over the first ``warmup_epochs`` (never the last epoch) the
learning rate of weights rises from 0 and that of biases falls from ``warmup_bias_lr`` to
the scheduled rate, SGD's momentum rises from ``warmup_momentum``, and gradient accumulation
ramps from 1 batch to the nominal ``nbs / batch`` so the first updates come sooner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from yolopc.config import TrainConfig

AUTO_SGD_STEPS = 10_000
"""With ``optimizer=auto``, runs of at least this many optimiser steps use SGD."""
AUTO_ADAMW_LR = 0.004
"""AdamW's learning rate with ``optimizer=auto``."""


def resolve_optimizer(config: TrainConfig, steps: int) -> TrainConfig:
    """``config`` with ``optimizer=auto`` replaced by the optimiser and rates it stands for.

    steps: optimiser steps of the whole run. Any other optimiser is returned unchanged.
    """
    if config.optimizer.lower() != "auto":
        return config
    if steps >= AUTO_SGD_STEPS:
        return replace(config, optimizer="SGD", lr0=0.01, momentum=0.937)
    return replace(config, optimizer="AdamW", lr0=AUTO_ADAMW_LR, momentum=0.9,
                   warmup_bias_lr=0.0)


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Three groups, as YOLOv5 and Ultralytics make them: conv and linear weights (with weight
    decay), other weights (norms, implicit layers; no decay) and biases (no decay). Each group
    carries its ``kind``: ``weight``, ``norm`` or ``bias``; warm-up treats biases apart."""
    groups: dict[str, list[nn.Parameter]] = {"weight": [], "norm": [], "bias": []}
    for module in model.modules():
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad:
                continue
            if name == "bias":
                groups["bias"].append(param)
            elif name == "weight" and isinstance(module, (nn.Conv1d, nn.Conv2d, nn.Linear)):
                groups["weight"].append(param)
            else:
                groups["norm"].append(param)
    return [{"params": params, "kind": kind,
             "weight_decay": weight_decay if kind == "weight" else 0.0}
            for kind, params in groups.items()]


def build_optimizer(model: nn.Module, config: TrainConfig, accumulate: int
                    ) -> torch.optim.Optimizer:
    """SGD (Nesterov) or AdamW over :func:`parameter_groups`; weight decay scaled to the
    nominal batch. ``config.optimizer`` must be resolved (see :func:`resolve_optimizer`)."""
    weight_decay = config.weight_decay * config.batch * accumulate / config.nbs
    groups = parameter_groups(model, weight_decay)
    name = config.optimizer.lower()
    if name == "sgd":
        return torch.optim.SGD(groups, lr=config.lr0, momentum=config.momentum, nesterov=True)
    if name == "adamw":
        return torch.optim.AdamW(groups, lr=config.lr0, betas=(config.momentum, 0.999))
    raise ValueError(f"optimizer {config.optimizer!r}: use auto, SGD or AdamW")


def lr_factor(config: TrainConfig, epoch: float) -> float:
    """Learning-rate multiplier at ``epoch``: from 1 down to ``lrf`` at the last epoch."""
    x = min(epoch / max(config.epochs, 1), 1.0)
    if config.schedule == "cosine":
        return ((1 - math.cos(math.pi * x)) / 2) * (config.lrf - 1) + 1
    if config.schedule == "linear":
        return (1 - x) * (1.0 - config.lrf) + config.lrf
    raise ValueError(f"schedule {config.schedule!r}: use cosine or linear")


def warmup_iterations(config: TrainConfig, batches_per_epoch: int) -> int:
    """Iterations of warm-up: ``warmup_epochs`` worth of batches, leaving the last epoch out."""
    epochs = min(config.warmup_epochs, max(config.epochs - 1, 0))
    return round(epochs * batches_per_epoch) if epochs > 0 else 0


@dataclass
class Schedule:
    """Sets the learning rate and momentum of every iteration and says how many batches the
    next optimiser step accumulates. ``nominal``: batches per step after warm-up."""

    optimizer: torch.optim.Optimizer
    config: TrainConfig
    nominal: int
    warmup: int

    def __call__(self, epoch: int, iteration: int) -> int:
        """Apply the rates of global ``iteration`` (in ``epoch``); returns the accumulation."""
        config = self.config
        target = config.lr0 * lr_factor(config, epoch)
        warming = iteration <= self.warmup and self.warmup > 0
        xp = [0, self.warmup]
        for group in self.optimizer.param_groups:
            if warming:
                start = config.warmup_bias_lr if group["kind"] == "bias" else 0.0
                group["lr"] = float(np.interp(iteration, xp, [start, target]))
                if "momentum" in group:
                    group["momentum"] = float(np.interp(
                        iteration, xp, [config.warmup_momentum, config.momentum]))
            else:
                group["lr"] = target
                if "momentum" in group:
                    group["momentum"] = config.momentum
        if not warming:
            return self.nominal
        return max(1, round(float(np.interp(iteration, xp, [1, self.nominal]))))
