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
import csv
import math
import random
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from yolopc.config import TrainConfig, numbered_folder
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.transforms import AugmentConfig
from yolopc.engine import distributed as dist
from yolopc.engine.ema import ModelEMA, unwrap
from yolopc.engine.evaluate import evaluate
from yolopc.engine.optim import Schedule, build_optimizer, resolve_optimizer, warmup_iterations
from yolopc.engine.precise_bn import cached_batches, recompute_bn_statistics
from yolopc.engine.train import train_one_epoch
from yolopc.losses.anchors import check_anchors
from yolopc.losses.criterion import PoseCriterion
from yolopc.models.checkpoint import (
    checkpoint_dict,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.viz.plots import plot_results

PLOT_EVERY_S = 30.0
PLOT_SHARE = 0.02
"""During training results.png is redrawn at most every ``PLOT_EVERY_S`` seconds, and so that
drawing takes at most ``PLOT_SHARE`` of the time: a plot costs 1-3 s on a small CPU, 7% of a
5-minute demo's epochs when redrawn after each of them."""


def plot_due(since_last_s: float, plot_cost_s: float) -> bool:
    """Whether results.png is redrawn now, ``since_last_s`` after the last drawing, which
    took ``plot_cost_s``."""
    return since_last_s > max(PLOT_EVERY_S, plot_cost_s / PLOT_SHARE)


def epochs_within(minutes: float, per_epoch_s: float, at_least: int = 1) -> int:
    """The epoch count whose end comes nearest ``minutes`` at ``per_epoch_s`` an epoch (at
    least ``at_least``): a time-limited run ends within half an epoch of its budget, on
    average at it."""
    return max(at_least, round(minutes * 60 / per_epoch_s))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def select_device(device: str) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:1``, or GPU indices (``0``, ``0,1``: under torchrun each rank
    takes its local GPU)."""
    device = str(device).strip().lower()
    if device == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine; use cpu")
    if device.startswith("cuda"):
        return torch.device(device)
    indices = [int(i) for i in device.split(",") if i.strip()]
    return torch.device("cuda", indices[dist.local_rank() % len(indices)])


def run_folder(config: TrainConfig) -> Path:
    """``project/name``, or ``project/name2``, ``name3``... when it exists (unless exist_ok)."""
    return numbered_folder(config.project, config.name, config.exist_ok)


def augment_config(config: TrainConfig) -> AugmentConfig:
    return AugmentConfig(degrees=config.degrees, translate=config.translate, scale=config.scale,
                         shear=config.shear, flipud=config.flipud, fliplr=config.fliplr,
                         mosaic=config.mosaic, hsv_h=config.hsv_h, hsv_s=config.hsv_s,
                         hsv_v=config.hsv_v)


def build_model(config: TrainConfig) -> YOLOPose:
    if config.weights:
        return model_from_checkpoint(load_checkpoint(Path(config.weights)), config.weights)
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


def build_criterion(model: YOLOPose, config: TrainConfig) -> PoseCriterion:
    """The loss of ``config`` for ``model`` (gains scaled as YOLOv7 does with ``gain_scaling``)."""
    box, obj, cls = config.box_weight, config.obj_weight, config.cls_weight
    if config.gain_scaling:
        levels = len(model.strides)
        box *= 3 / levels
        cls *= model.config.num_classes / 80 * 3 / levels
        obj *= (config.imgsz / 640) ** 2 * 3 / levels
    return PoseCriterion(
        model, box_loss=model.config.box_loss, kpt_loss_sigmas=config.kpt_loss_sigmas,
        anchor_t=config.anchor_t, box_weight=box, obj_weight=obj, cls_weight=cls,
        kpt_weight=config.kpt_weight, kpt_vis_weight=config.kpt_vis_weight,
        kpt_l1_weight=config.kpt_l1_weight, assigner=config.assigner,
        obj_target=config.obj_target)


def loss_sigmas(config: TrainConfig, epoch: int) -> tuple[float, ...]:
    """The OKS loss sigma of every slot at ``epoch``: ``kpt_loss_sigmas``, or with
    ``kpt_sigma_final`` their geometric path to it, reached at the last epoch."""
    if config.kpt_sigma_final <= 0:
        return tuple(config.kpt_loss_sigmas)
    share = epoch / max(config.epochs - 1, 1)
    return tuple(s * (config.kpt_sigma_final / s) ** min(share, 1.0)
                 for s in config.kpt_loss_sigmas)


def _column(name: str) -> str:
    """results.csv column of a training statistic: losses under ``train/``, gradient norms
    (``grad/``) and assignment statistics (``pos/``) as they are."""
    return name if name.startswith(("grad/", "pos/")) else f"train/{name}"


def metric_columns(metrics: dict[str, Any]) -> dict[str, float]:
    """results.csv columns of the val metrics: every number, and every mapping of numbers
    one level down as ``key/name`` (``nme_per_keypoint/bud_top``, ``picking_point_px/median``);
    per-class and breakdown tables stay in ``metrics.json``."""
    columns = {}
    for key, value in metrics.items():
        if isinstance(value, (int, float)):
            columns[key] = round(float(value), 5)
        elif isinstance(value, dict) and value and all(
                isinstance(v, (int, float)) for v in value.values()):
            columns.update({f"{key}/{name}": round(float(v), 5) for name, v in value.items()})
    return columns


def _write_results(path: Path, row: dict[str, Any]) -> None:
    """Append ``row`` to results.csv under its header; a row with new columns rewrites the
    file with the wider header (earlier rows get empty cells there)."""
    rows: list[dict[str, Any]] = []
    header = list(row)
    if path.exists():
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            rows = list(reader)
            header = list(reader.fieldnames or [])
    if not path.exists() or not set(row) <= set(header):
        header += [key for key in row if key not in header]
        with path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=header)
            writer.writeheader()
            writer.writerows(rows + [row])
        return
    with path.open("a", newline="") as handle:
        csv.DictWriter(handle, fieldnames=header).writerow(row)


def inference_state(state: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint without its training state (optimiser, raw weights): what best.pt holds."""
    return {k: v for k, v in state.items() if k != "train_state"}


def fitness(metrics: dict[str, Any]) -> float:
    """Mean of box AP50-95 and pose AP50-95: what ``best.pt`` maximises."""
    return 0.5 * (float(metrics.get("box_AP50_95", 0.0)) + float(metrics.get("pose_AP50_95", 0.0)))


def _epoch_line(row: dict[str, Any]) -> str:
    shown = ("epoch", "train/loss", "box_AP50", "pose_AP50", "APK", "NME", "fitness", "seconds")
    return "  ".join(f"{k} {row[k]:.4g}" if isinstance(row[k], float) else f"{k} {row[k]}"
                     for k in shown if k in row)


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

    device = select_device(config.device)
    seed_everything(config.seed)
    train_set = TeaShootDataset(config.data, "train", config.imgsz, augment_config(config),
                                cache=config.cache, seed=config.seed)
    val_set = None
    if config.val and train_set.info.splits.get("val") and any(
            train_set.info.image_dir("val").iterdir()):
        val_set = TeaShootDataset(config.data, "val", config.imgsz, False, cache=config.cache)

    model = build_model(config)
    start_epoch, best_fitness = 0, -1.0
    if checkpoint is not None:
        model.load_state_dict(checkpoint["train_state"]["model"])
        start_epoch = checkpoint["epoch"] + 1
        best_fitness = checkpoint["train_state"]["best_fitness"]
    elif config.autoanchor:
        anchors, report = check_anchors(model.anchors, train_set, config.imgsz,
                                        config.anchor_t, seed=config.seed,
                                        bpr_threshold=config.anchor_bpr)
        log(report["message"])
        model.set_anchors(anchors)
    # channels-last: 1.15x faster training steps on a CPU (oneDNN), the usual layout on a GPU
    model.to(device, memory_format=torch.channels_last)

    accumulate = max(round(config.nbs / (config.batch * dist.world_size())), 1)
    if config.optimizer.lower() == "auto":
        images_per_step = max(config.batch * dist.world_size(), config.nbs)
        steps = math.ceil(len(train_set) / images_per_step) * config.epochs
        # With a time limit, `epochs` is only a bound and the run counts as short: the demo's
        # bound of 300 epochs at batch 8 would count 14400 steps, and SGD learns nothing in 5 min.
        counted = 0 if config.time_limit else steps
        config = resolve_optimizer(config, counted)
        length = f"{steps} steps" if counted else f"a run of {config.time_limit:g} minutes"
        log(f"optimizer auto: {config.optimizer} lr0 {config.lr0:g} momentum "
            f"{config.momentum:g} for {length}")
        if is_main:
            config.save(run_dir / "config.yaml")
    optimizer = build_optimizer(model, config, accumulate)
    ema = ModelEMA(model, tau=config.ema_tau) if config.ema else None
    if checkpoint is not None:
        optimizer.load_state_dict(checkpoint["train_state"]["optimizer"])
        if ema is not None:
            ema.model.load_state_dict(checkpoint["model_state"])
            ema.updates = checkpoint["train_state"]["ema_updates"]
    criterion = build_criterion(model, config)
    train_model = dist.wrap(model, device)
    scaler = torch.amp.GradScaler("cuda") if device.type == "cuda" and config.amp else None

    sampler = dist.sampler(train_set, shuffle=True, seed=config.seed)
    loader = build_dataloader(train_set, config.batch, shuffle=sampler is None,
                              workers=config.workers, seed=config.seed, drop_last=False,
                              sampler=sampler)
    val_loader = (build_dataloader(val_set, config.batch, workers=config.workers)
                  if val_set is not None and is_main else None)
    bn_batches = cached_batches(build_dataloader(
        TeaShootDataset(config.data, "train", config.imgsz, False, cache=config.cache),
        config.batch, workers=config.workers), config.precise_bn) if is_main else []
    schedule = Schedule(optimizer, config, accumulate, warmup_iterations(config, len(loader)))
    grad_groups = gradient_groups(model)
    sigmas = train_set.info.eval_oks_sigmas
    stale = 0 if checkpoint is None else checkpoint["train_state"].get("stale_epochs", 0)

    fit_started = last_plot = time.time()
    # seconds of the time limit used by the run this one resumes (fit_started counts the rest)
    spent_before = 0.0 if checkpoint is None else checkpoint["train_state"].get("elapsed_s", 0.0)
    plot_cost = 0.0
    # A time-limited run re-estimates config.epochs (which the schedule reads) every epoch,
    # never beyond the epochs asked for; a resumed run keeps that bound, not its last estimate.
    requested_epochs = config.epochs if checkpoint is None else int(
        checkpoint["train_state"].get("epoch_bound", config.epochs))
    state = None
    with interrupt_hint(weights_dir / "last.pt", log):
        for epoch in range(start_epoch, requested_epochs):
            started = time.time()
            seed_everything(config.seed + epoch)
            train_set.reseed(config.seed + epoch)
            dist.set_epoch(loader, config.seed + epoch)
            if config.close_mosaic and epoch >= config.epochs - config.close_mosaic:
                train_set.augment.mosaic = 0.0
            criterion.sigmas = torch.tensor(loss_sigmas(config, epoch), dtype=torch.float32)
            losses = train_one_epoch(
                train_model, criterion, loader, optimizer, device, epoch, ema=ema,
                schedule=lambda i, e=epoch: schedule(e, i), scaler=scaler, bf16=config.bf16,
                amp=config.amp, clip_grad=config.clip_grad, first_iteration=epoch * len(loader),
                grad_groups=grad_groups, progress=progress and is_main, log=log)
            if config.time_limit:  # re-estimated each epoch (saved with the checkpoint)
                ran_s = time.time() - fit_started
                per_epoch = ran_s / (epoch + 1 - start_epoch)
                left_s = config.time_limit * 60 - spent_before - ran_s
                fits = epoch + 1 + epochs_within(left_s / 60, per_epoch, at_least=0)
                fits = dist.broadcast_int(min(requested_epochs, fits))
                if fits != config.epochs:
                    config.epochs = fits
                    log(f"time limit {config.time_limit:g} min: training {config.epochs} epochs "
                        f"({per_epoch:.0f} s each)")
            stop = False
            if is_main:
                eval_model = ema.model if ema is not None else unwrap(model)
                if config.precise_bn:
                    recompute_bn_statistics(
                        eval_model, (b.to(device).float().div_(255) for b in bn_batches),
                        config.precise_bn)
                metrics = {}
                if val_loader is not None:
                    metrics = evaluate(eval_model, val_loader, device, conf=config.val_conf,
                                       iou=config.val_iou, max_det=config.max_det, sigmas=sigmas,
                                       progress=progress)
                # Without validation every epoch counts as the best so far: best.pt is the latest,
                # written once at the end (see below) instead of after every epoch.
                score = fitness(metrics) if metrics else float(epoch)
                improved = score > best_fitness
                best_fitness = max(best_fitness, score)
                stale = 0 if improved else stale + 1
                state = checkpoint_dict(
                    eval_model, config.imgsz, config.to_dict(), metrics, epoch=epoch,
                    train_state={"model": unwrap(model).state_dict(),
                                 "optimizer": optimizer.state_dict(),
                                 "ema_updates": ema.updates if ema is not None else 0,
                                 "best_fitness": best_fitness, "stale_epochs": stale,
                                 "elapsed_s": spent_before + time.time() - fit_started,
                                 "epoch_bound": requested_epochs})
                save_checkpoint(weights_dir / "last.pt", state)
                if improved and metrics:  # best.pt is for inference: no optimiser or raw weights
                    save_checkpoint(weights_dir / "best.pt", inference_state(state))
                row = {"epoch": epoch, **{_column(k): round(v, 5) for k, v in losses.items()},
                       **metric_columns(metrics),
                       "lr": optimizer.param_groups[0]["lr"], "fitness": round(fitness(metrics), 5),
                       "seconds": round(time.time() - started, 1)}
                _write_results(run_dir / "results.csv", row)
                if plot_due(time.time() - last_plot, plot_cost):
                    plot_started = time.time()
                    plot_results(run_dir / "results.csv", run_dir / "results.png")
                    last_plot = time.time()
                    plot_cost = last_plot - plot_started
                log(_epoch_line(row))
                if config.patience and stale >= config.patience:
                    log(f"no improvement for {stale} epochs (patience {config.patience}); stopping")
                    stop = True
            stop = stop or epoch + 1 >= config.epochs
            if dist.broadcast_flag(stop):
                break
    if is_main and state is not None:
        plot_results(run_dir / "results.csv", run_dir / "results.png")
        if not state["metrics"]:
            save_checkpoint(weights_dir / "best.pt", inference_state(state))
    dist.cleanup()
    return run_dir

