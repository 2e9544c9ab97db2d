"""The training loop: data, model, anchors, optimiser, schedule, EMA, checkpoints, resume.

``fit(config)`` trains for ``config.epochs`` epochs in ``runs/train/NAME``:

    weights/last.pt   after every epoch (atomic: temporary file, then os.replace)
    weights/best.pt   whenever fitness (mean of box and pose AP50-95 on val) improves;
                      without validation, the final weights, written when training ends
    results.csv       one row per epoch: losses, metrics, learning rate
    results.png       the same, plotted during training (see PLOT_EVERY_S) and at the end
    config.yaml       the full configuration

Each epoch reseeds every random generator from ``seed + epoch``, so a run resumed from
``last.pt`` continues exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from yolopc.config import TrainConfig, numbered_folder
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.device import select_device
from yolopc.engine import distributed as dist
from yolopc.engine.ema import ModelEMA, unwrap
from yolopc.engine.evaluate import evaluate
from yolopc.engine.optim import Schedule, build_optimizer, resolve_optimizer, warmup_iterations
from yolopc.engine.precise_bn import cached_batches, recompute_bn_statistics
from yolopc.engine.run_log import RunLog
from yolopc.engine.train import train_one_epoch
from yolopc.losses.anchors import check_anchors
from yolopc.losses.criterion import PoseCriterion, training_criterion
from yolopc.models.checkpoint import (
    checkpoint_dict,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.weights import SCRATCH


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def run_folder(config: TrainConfig) -> Path:
    """``project/name``, or ``project/name2``, ``name3``... when it exists (unless exist_ok)."""
    return numbered_folder(config.project, config.name, config.exist_ok)


def build_model(config: TrainConfig) -> YOLOPose:
    """The network to train: from ``weights`` (a checkpoint, or shipped weights by name such as
    ``yolo-pc-n-synth``), else a new ``model`` preset (also with ``weights`` none)."""
    if config.weights and config.weights.lower() not in SCRATCH:
        return model_from_checkpoint(load_checkpoint(config.weights), config.weights)
    return YOLOPose(preset(config.model))


def gradient_groups(model: nn.Module) -> dict[str, list[nn.Parameter]]:
    """Parameters by part of the network, for the gradient norms in ``results.csv``: ``stem``,
    ``stage1`` .. ``stage5``, ``neck``, ``head.det`` (boxes, objectness, classes) and
    ``head.kpt`` (keypoint towers)."""
    model = unwrap(model)
    groups: dict[str, list[nn.Parameter]] = {}
    for name, param in model.named_parameters():
        parts = name.split(".")
        if parts[0] == "backbone":
            group = "stem" if parts[1] == "stem" else f"stage{int(parts[2]) + 1}"
        elif parts[0] == "head":
            group = "head.kpt" if parts[1] == "kpt" else "head.det"
        else:
            group = parts[0]
        groups.setdefault(group, []).append(param)
    return groups


def loss_sigmas(config: TrainConfig, epoch: int) -> tuple[float, ...]:
    """The OKS loss sigma of every slot at ``epoch``: ``kpt_loss_sigmas``, or with
    ``kpt_sigma_final`` their geometric path to it, reached at the last epoch."""
    if config.kpt_sigma_final <= 0:
        return tuple(config.kpt_loss_sigmas)
    share = epoch / max(config.epochs - 1, 1)
    return tuple(s * (config.kpt_sigma_final / s) ** min(share, 1.0)
                 for s in config.kpt_loss_sigmas)


def fitness(metrics: dict[str, Any]) -> float:
    """Mean of box AP50-95 and pose AP50-95: what ``best.pt`` maximises."""
    return 0.5 * (float(metrics.get("box_AP50_95", 0.0)) + float(metrics.get("pose_AP50_95", 0.0)))


def inference_state(state: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint without its training state (optimiser, raw weights): what best.pt holds."""
    return {k: v for k, v in state.items() if k != "train_state"}


def epochs_within(minutes: float, per_epoch_s: float, at_least: int = 1) -> int:
    """The epoch count whose end comes nearest ``minutes`` at ``per_epoch_s`` an epoch (at
    least ``at_least``): a time-limited run ends within half an epoch of its budget, on
    average at it."""
    return max(at_least, round(minutes * 60 / per_epoch_s))


class TimeBudget:
    """``time_limit`` minutes of training, re-estimated after every epoch.

    ``bound``: the epochs asked for (a resumed run keeps its first run's bound, not its last
    estimate); ``spent_s``: seconds the runs this one resumes already used.
    """

    def __init__(self, minutes: float, bound: int, spent_s: float = 0.0) -> None:
        self.minutes, self.bound, self.spent_s = minutes, bound, spent_s
        self.started = time.time()

    def elapsed_s(self) -> float:
        """Seconds of the limit used so far, by this run and the ones it resumes."""
        return self.spent_s + time.time() - self.started

    def epochs(self, epoch: int, first_epoch: int) -> int:
        """After ``epoch`` (this run began at ``first_epoch``): the epoch count whose end comes
        nearest the limit at the mean epoch time so far, never above ``bound``."""
        ran_s = time.time() - self.started
        per_epoch = ran_s / (epoch + 1 - first_epoch)
        left_s = self.minutes * 60 - self.spent_s - ran_s
        return min(self.bound, epoch + 1 + epochs_within(left_s / 60, per_epoch, at_least=0))


@dataclass
class Progress:
    """Where training stands: what a checkpoint's ``train_state`` carries between epochs."""

    start_epoch: int = 0
    best_fitness: float = -1.0
    stale_epochs: int = 0

    def record(self, metrics: dict[str, Any], epoch: int) -> bool:
        """Count an epoch's validation; True when it is the best so far. Without validation
        every epoch counts as the best (best.pt is then the latest)."""
        score = fitness(metrics) if metrics else float(epoch)
        improved = score > self.best_fitness
        self.best_fitness = max(self.best_fitness, score)
        self.stale_epochs = 0 if improved else self.stale_epochs + 1
        return improved


def _resume_state(config: TrainConfig) -> tuple[TrainConfig, dict[str, Any], Path]:
    """Config, checkpoint and run folder of the run that ``config.resume`` points at."""
    target = config.resume
    path = Path(target) if isinstance(target, str) else (
        Path(config.project) / config.name / "weights" / "last.pt")
    checkpoint = load_checkpoint(path)
    if "train_state" not in checkpoint:
        raise ValueError(f"{path}: has no training state to resume from")
    saved = TrainConfig.from_dict(checkpoint["train_args"])
    return saved, checkpoint, path.parent.parent


@contextlib.contextmanager
def interrupt_hint(last: Path, log: Callable[[str], Any]) -> Iterator[None]:
    """On Ctrl-C, say where the last finished epoch is and how to go on, then stop."""
    try:
        yield
    except KeyboardInterrupt:
        if last.is_file():
            log(f"\ninterrupted: {last} holds the last finished epoch; "
                f"`yolopc train --resume {last}` continues the run")
        else:
            log("\ninterrupted before the first epoch ended: nothing to resume")
        raise


def build_datasets(config: TrainConfig) -> tuple[TeaShootDataset, TeaShootDataset | None]:
    """The augmented train split and the val split (None without one, or with ``val`` off)."""
    train_set = TeaShootDataset(config.data, "train", config.imgsz, config.augment,
                                cache=config.cache, seed=config.seed)
    val_set = None
    if config.val and train_set.info.splits.get("val") and any(
            train_set.info.image_dir("val").iterdir()):
        val_set = TeaShootDataset(config.data, "val", config.imgsz, False, cache=config.cache)
    return train_set, val_set


def choose_optimizer(config: TrainConfig, train_images: int, log: Callable[[str], Any]
                     ) -> TrainConfig:
    """``optimizer=auto`` resolved for this run's length (:func:`resolve_optimizer`)."""
    if config.optimizer.lower() != "auto":
        return config
    images_per_step = max(config.batch * dist.world_size(), config.nbs)
    steps = math.ceil(train_images / images_per_step) * config.epochs
    # With a time limit, `epochs` is only a bound and the run counts as short: the demo's
    # bound of 300 epochs at batch 8 would count 14400 steps, and SGD learns nothing in 5 min.
    counted = 0 if config.time_limit else steps
    config = resolve_optimizer(config, counted)
    length = f"{steps} steps" if counted else f"a run of {config.time_limit:g} minutes"
    log(f"optimizer auto: {config.optimizer} lr0 {config.lr0:g} momentum "
        f"{config.momentum:g} for {length}")
    return config


def begin_epoch(config: TrainConfig, epoch: int, train_set: TeaShootDataset,
                loader: DataLoader, criterion: PoseCriterion) -> None:
    """Every random generator reseeded from ``seed + epoch`` (a resumed run continues exactly),
    mosaic off for the last ``close_mosaic`` epochs, the loss sigmas of this epoch."""
    seed_everything(config.seed + epoch)
    train_set.reseed(config.seed + epoch)
    dist.set_epoch(loader, config.seed + epoch)
    if config.close_mosaic and epoch >= config.epochs - config.close_mosaic:
        train_set.augment.mosaic = 0.0
    criterion.sigmas = torch.tensor(loss_sigmas(config, epoch), dtype=torch.float32)


def apply_time_limit(config: TrainConfig, budget: TimeBudget, epoch: int, first_epoch: int,
                     log: Callable[[str], Any]) -> None:
    """Set ``config.epochs`` (which the schedule reads) to what fits the time limit now, the
    same on every rank."""
    fits = dist.broadcast_int(budget.epochs(epoch, first_epoch))
    if fits != config.epochs:
        config.epochs = fits
        per_epoch = (time.time() - budget.started) / (epoch + 1 - first_epoch)
        log(f"time limit {config.time_limit:g} min: training {config.epochs} epochs "
            f"({per_epoch:.0f} s each)")


def prepare_model(config: TrainConfig, checkpoint: dict[str, Any] | None,
                  train_set: TeaShootDataset, device: torch.device,
                  log: Callable[[str], Any]) -> tuple[YOLOPose, Progress]:
    """The network on ``device`` (channels-last) and where its training stands: restored from
    a resumed run's ``checkpoint``, or new with anchors fitted to the training boxes."""
    model = build_model(config)
    state = Progress()
    if checkpoint is not None:
        model.load_state_dict(checkpoint["train_state"]["model"])
        saved = checkpoint["train_state"]
        state = Progress(checkpoint["epoch"] + 1, saved["best_fitness"],
                         saved.get("stale_epochs", 0))
    elif config.autoanchor:
        anchors, report = check_anchors(model.anchors, train_set, config.imgsz,
                                        config.anchor_t, seed=config.seed,
                                        bpr_threshold=config.anchor_bpr)
        log(report["message"])
        model.set_anchors(anchors)
    # channels-last: oneDNN's fast layout on a CPU, the usual one on a GPU
    model.to(device, memory_format=torch.channels_last)
    return model, state


def restore_optimisation(checkpoint: dict[str, Any], optimizer: torch.optim.Optimizer,
                         ema: ModelEMA | None) -> None:
    """The optimiser's and the EMA's state of a resumed run."""
    optimizer.load_state_dict(checkpoint["train_state"]["optimizer"])
    if ema is not None:
        ema.model.load_state_dict(checkpoint["model_state"])
        ema.updates = checkpoint["train_state"]["ema_updates"]


def build_loaders(config: TrainConfig, train_set: TeaShootDataset,
                  val_set: TeaShootDataset | None, is_main: bool
                  ) -> tuple[DataLoader, DataLoader | None, list[torch.Tensor]]:
    """The training loader (a distributed sampler under torchrun), the val loader (rank 0) and
    the unaugmented training batches that ``precise_bn`` recomputes BatchNorm statistics on."""
    sampler = dist.sampler(train_set, shuffle=True, seed=config.seed)
    loader = build_dataloader(train_set, config.batch, shuffle=sampler is None,
                              workers=config.workers, seed=config.seed, drop_last=False,
                              sampler=sampler)
    val_loader = (build_dataloader(val_set, config.batch, workers=config.workers)
                  if val_set is not None and is_main else None)
    bn_batches = cached_batches(build_dataloader(
        TeaShootDataset(config.data, "train", config.imgsz, False, cache=config.cache),
        config.batch, workers=config.workers), config.precise_bn) if is_main else []
    return loader, val_loader, bn_batches


def validate(model: nn.Module, val_loader: Any, bn_batches: list[torch.Tensor],
             config: TrainConfig, device: torch.device, sigmas: Any,
             progress: bool) -> dict[str, Any]:
    """BatchNorm statistics recomputed (``precise_bn``), then the val metrics ({} without a
    val split)."""
    if config.precise_bn:
        recompute_bn_statistics(model, (b.to(device).float().div_(255) for b in bn_batches),
                                config.precise_bn)
    if val_loader is None:
        return {}
    return evaluate(model, val_loader, device, conf=config.val_conf, iou=config.val_iou,
                    max_det=config.max_det, sigmas=sigmas, progress=progress)


def save_epoch(weights_dir: Path, eval_model: nn.Module, model: nn.Module,
               optimizer: torch.optim.Optimizer, ema: ModelEMA | None, config: TrainConfig,
               metrics: dict[str, Any], epoch: int, progress: Progress, budget: TimeBudget,
               improved: bool) -> dict[str, Any]:
    """last.pt after every epoch, best.pt when it improved (both atomic); the state saved."""
    state = checkpoint_dict(
        eval_model, config.imgsz, config.to_dict(), metrics, epoch=epoch,
        train_state={"model": unwrap(model).state_dict(), "optimizer": optimizer.state_dict(),
                     "ema_updates": ema.updates if ema is not None else 0,
                     "best_fitness": progress.best_fitness,
                     "stale_epochs": progress.stale_epochs, "elapsed_s": budget.elapsed_s(),
                     "epoch_bound": budget.bound})
    save_checkpoint(weights_dir / "last.pt", state)
    if improved and metrics:  # best.pt is for inference: no optimiser or raw weights
        save_checkpoint(weights_dir / "best.pt", inference_state(state))
    return state


def fit(config: TrainConfig, progress: bool = True) -> Path:
    """Train as ``config`` says; returns the run folder."""
    checkpoint = None
    if config.resume:
        config, checkpoint, run_dir = _resume_state(config)
    else:
        run_dir = run_folder(config)
    dist.setup()
    is_main = dist.is_main_process()
    log = print if is_main else (lambda *_: None)
    weights_dir = run_dir / "weights"
    if is_main:
        weights_dir.mkdir(parents=True, exist_ok=True)
        config.save(run_dir / "config.yaml")

    # build: data, model (anchors), optimiser, EMA, loss, loaders, schedule
    device = select_device(config.device)
    seed_everything(config.seed)
    train_set, val_set = build_datasets(config)
    model, state = prepare_model(config, checkpoint, train_set, device, log)
    accumulate = max(round(config.nbs / (config.batch * dist.world_size())), 1)
    if config.optimizer.lower() == "auto":
        config = choose_optimizer(config, len(train_set), log)
        if is_main:
            config.save(run_dir / "config.yaml")
    optimizer = build_optimizer(model, config, accumulate)
    ema = ModelEMA(model, tau=config.ema_tau) if config.ema else None
    if checkpoint is not None:
        restore_optimisation(checkpoint, optimizer, ema)
    criterion = training_criterion(model, config.loss, config.imgsz, config.gain_scaling)
    train_model = dist.wrap(model, device)
    scaler = torch.amp.GradScaler("cuda") if device.type == "cuda" and config.amp else None
    loader, val_loader, bn_batches = build_loaders(config, train_set, val_set, is_main)
    schedule = Schedule(optimizer, config, accumulate, warmup_iterations(config, len(loader)))
    grad_groups = gradient_groups(model)
    sigmas = train_set.info.eval_oks_sigmas
    saved = checkpoint["train_state"] if checkpoint is not None else {}
    # A time-limited run re-estimates config.epochs (which the schedule reads) every epoch.
    budget = TimeBudget(config.time_limit, int(saved.get("epoch_bound", config.epochs)),
                        saved.get("elapsed_s", 0.0))
    run_log = RunLog(run_dir)

    # loop: train an epoch, validate, save, log
    last = None
    with interrupt_hint(weights_dir / "last.pt", log):
        for epoch in range(state.start_epoch, budget.bound):
            started = time.time()
            begin_epoch(config, epoch, train_set, loader, criterion)
            losses = train_one_epoch(
                train_model, criterion, loader, optimizer, device, epoch, ema=ema,
                schedule=lambda i, e=epoch: schedule(e, i), scaler=scaler, bf16=config.bf16,
                amp=config.amp, clip_grad=config.clip_grad, first_iteration=epoch * len(loader),
                grad_groups=grad_groups, progress=progress and is_main, log=log)
            if config.time_limit:
                apply_time_limit(config, budget, epoch, state.start_epoch, log)
            stop = False
            if is_main:
                eval_model = ema.model if ema is not None else unwrap(model)
                metrics = validate(eval_model, val_loader, bn_batches, config, device, sigmas,
                                   progress)
                improved = state.record(metrics, epoch)
                last = save_epoch(weights_dir, eval_model, model, optimizer, ema, config,
                                  metrics, epoch, state, budget, improved)
                log(run_log.add(epoch, losses, metrics, optimizer.param_groups[0]["lr"],
                                fitness(metrics), time.time() - started))
                if config.patience and state.stale_epochs >= config.patience:
                    log(f"no improvement for {state.stale_epochs} epochs (patience "
                        f"{config.patience}); stopping")
                    stop = True
            stop = stop or epoch + 1 >= config.epochs
            if dist.broadcast_flag(stop):
                break

    # save: the final plot, and best.pt of a run without validation
    if is_main and last is not None:
        run_log.close()
        if not last["metrics"]:
            save_checkpoint(weights_dir / "best.pt", inference_state(last))
    dist.cleanup()
    return run_dir
