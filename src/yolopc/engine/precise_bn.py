"""Precise BatchNorm statistics (Wu and Johnson, "Rethinking 'Batch' in BatchNorm", 2021).

BatchNorm's running averages lag behind the weights, badly so in short runs, with small
batches and on the coarsest levels (a 4 x 4 map at stride 64 on a 256 px input): evaluation
then sees statistics that no longer fit the network. Before evaluating or saving, the
statistics are recomputed as exact averages over a number of training batches.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import torch
from torch import nn


@torch.no_grad()
def recompute_bn_statistics(model: nn.Module, images: Iterable[torch.Tensor],
                            max_batches: int = 16) -> int:
    """Replace every BatchNorm's running mean and variance by their average over up to
    ``max_batches`` batches of ``images`` ((B, 3, H, W) tensors on the model's device).

    Weights are untouched; returns the number of batches used (0 leaves the model as it was).
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return 0
    saved = [(m.momentum, m.running_mean.clone(), m.running_var.clone()) for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    was_training = model.training
    model.train()
    used = 0
    for batch in images:
        if used >= max_batches:
            break
        model(batch)
        used += 1
    model.train(was_training)
    for m, (momentum, mean, var) in zip(norms, saved):
        m.momentum = momentum
        if used == 0:
            m.running_mean.copy_(mean)
            m.running_var.copy_(var)
    return used


def cached_batches(loader: Iterable[dict], count: int) -> list[torch.Tensor]:
    """The ``images`` of the first ``count`` batches of ``loader``, kept as uint8 (B, 3, H, W):
    exact for loader images (k / 255) at a quarter of the memory. The same batches then serve
    every recomputation, without reading and letterboxing them again each epoch."""
    if count <= 0:  # not even start the loader (and its workers)
        return []
    return [batch["images"].mul(255).round_().to(torch.uint8)
            for batch in itertools.islice(loader, count)]
