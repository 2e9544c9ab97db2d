"""Optimiser choice, parameter groups and warm-up of the training loop."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from yolopc.config import TrainConfig
from yolopc.engine.optim import (
    AUTO_ADAMW_LR,
    Schedule,
    build_optimizer,
    parameter_groups,
    resolve_optimizer,
    warmup_iterations,
)
from yolopc.models.common import Conv, ImplicitAdd


def test_auto_picks_adamw_for_short_runs_and_sgd_for_long_ones():
    short = resolve_optimizer(TrainConfig(optimizer="auto"), steps=900)
    assert (short.optimizer, short.lr0, short.momentum, short.warmup_bias_lr) == (
        "AdamW", AUTO_ADAMW_LR, 0.9, 0.0)
    long = resolve_optimizer(TrainConfig(optimizer="auto"), steps=20_000)
    assert (long.optimizer, long.lr0, long.momentum) == ("SGD", 0.01, 0.937)
    chosen = TrainConfig(optimizer="SGD", lr0=0.02)
    assert resolve_optimizer(chosen, steps=10) is chosen


def test_groups_decay_conv_weights_only_and_single_out_biases():
    model = nn.Sequential(Conv(3, 8, 3), ImplicitAdd(8), nn.Conv2d(8, 4, 1))
    groups = {g["kind"]: g for g in parameter_groups(model, 5e-4)}
    count = {kind: len(g["params"]) for kind, g in groups.items()}
    assert count == {"weight": 2, "norm": 2, "bias": 2}  # BN weight + implicit; BN + conv bias
    assert groups["weight"]["weight_decay"] == 5e-4
    assert groups["norm"]["weight_decay"] == groups["bias"]["weight_decay"] == 0.0


def _schedule(**settings) -> Schedule:
    model = nn.Sequential(Conv(3, 8, 3), nn.Conv2d(8, 4, 1))
    config = TrainConfig(**settings)
    optimizer = build_optimizer(model, config, accumulate=4)
    return Schedule(optimizer, config, nominal=4, warmup=warmup_iterations(config, 10))


def test_warm_up_raises_weights_from_zero_lowers_biases_and_ramps_accumulation():
    schedule = _schedule(optimizer="SGD", lr0=0.01, warmup_epochs=2, epochs=10,
                         warmup_bias_lr=0.1, schedule="linear", lrf=0.01)
    assert schedule.warmup == 20
    assert schedule(0, 0) == 1
    rates = {g["kind"]: g["lr"] for g in schedule.optimizer.param_groups}
    assert rates == {"weight": 0.0, "norm": 0.0, "bias": pytest.approx(0.1)}
    assert schedule.optimizer.param_groups[0]["momentum"] == pytest.approx(0.8)
    assert schedule(1, 10) in (2, 3)  # half way: accumulation half way from 1 to 4
    assert schedule(2, 20) == 4
    after = {g["kind"]: g["lr"] for g in schedule.optimizer.param_groups}
    assert list(after.values()) == pytest.approx([0.01 * (1 - 0.2 * 0.99)] * 3)
    assert schedule(5, 50) == 4


def test_warm_up_never_takes_the_last_epoch_and_can_be_off():
    assert warmup_iterations(TrainConfig(warmup_epochs=3, epochs=2), 10) == 10
    assert warmup_iterations(TrainConfig(warmup_epochs=0, epochs=5), 10) == 0
    schedule = _schedule(optimizer="AdamW", warmup_epochs=0, epochs=5)
    assert schedule(0, 0) == 4
    assert "momentum" not in schedule.optimizer.param_groups[0]
    assert isinstance(schedule.optimizer, torch.optim.AdamW)
