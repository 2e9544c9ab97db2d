"""CPU training-step time and peak memory of yolopc presets beside Ultralytics pose models.

One step is forward + loss + backward + gradient clipping (norm 10, as both trainers do) +
optimiser step, on the same batch for every model: ``--batch`` images of ``--imgsz`` pixels drawn
by our loader from a small synthetic dataset, with our default training augmentation (mosaic
on). yolopc presets use :class:`~yolopc.losses.criterion.PoseCriterion` with the default
``TrainConfig`` gains; Ultralytics models (built from their YAML with 2 classes and 6 keypoints,
see ``benchmarks/helpers/peers.py``) use their own loss through ``model.loss(batch)``, with the same
targets in their batch format and their default hyperparameters. Every model gets the same
optimiser, SGD with Nesterov momentum (lr 0.01, momentum 0.937); EMA updates and gradient
accumulation are left out, as is data loading. The models take turns step by step (so that
load from other processes slows all alike) and the median of ``--steps`` steps after
``--warmup`` is reported. Peak memory comes from a fresh subprocess per model: the maximum
resident set size (``VmHWM``) after loading the batch and running ``--memory-steps`` steps.

    python benchmarks/train_speed.py                  # yolo-pc-n, yolov8n-pose, yolo26n-pose
    python benchmarks/train_speed.py --models yolo-pc-n --peers yolov8n-pose --steps 5
    python benchmarks/train_speed.py --models yolo-pc-n yolo-pc-n+kpt_refine=32 --peers yolov8n-pose

A model ``PRESET+KEY=VALUE+...`` is the preset with those ``ModelConfig`` fields changed;
a name ending in ``:modules`` trains its conv blocks' BatchNorm and SiLU as separate modules,
as before :mod:`yolopc.models.bn_silu` (the same network: its memory and time against today's):

    python benchmarks/train_speed.py --models yolo-pc-n yolo-pc-n:modules --peers yolov8n-pose

Prints a table and writes ``docs/results/train_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

from helpers import RESULTS, cpu_name, our_model
from helpers.peers import is_peer, own_peak_rss_mib, peer_model
from yolopc.config import TrainConfig
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.synth import synthesize
from yolopc.losses.criterion import training_criterion
from yolopc.models import common

OURS = ("yolo-pc-n",)
MODULES = "modules"
"""The model-name suffix for BatchNorm and SiLU as separate modules."""
PEERS = ("yolov8n-pose", "yolo26n-pose")
CLIP_NORM = 10.0

Step = Callable[[], dict[str, float]]


def make_dataset(folder: Path, images: int, seed: int) -> Path:
    """A converted synthetic dataset (320 x 240 photos) in ``folder``; returns its dataset.yaml."""
    synthesize(folder / "labelme", images, seed=seed, size=(320, 240), difficulty="normal")
    convert_labelme(folder / "labelme", folder / "dataset", ConvertOptions(seed=seed),
                    progress=False)
    return folder / "dataset" / "dataset.yaml"


def training_batch(data: Path, imgsz: int, batch: int, seed: int) -> dict[str, Any]:
    """The first batch our training loader gives, with the default augmentation (mosaic on)."""
    dataset = TeaShootDataset(data, "train", imgsz, TrainConfig().augment, seed=seed)
    loader = build_dataloader(dataset, batch, shuffle=True, workers=0, seed=seed, drop_last=True)
    return next(iter(loader))


def ultralytics_batch(batch: dict[str, Any]) -> dict[str, torch.Tensor]:
    """Our loader's batch in Ultralytics' training format: ``img`` (B, 3, S, S) in 0..1,
    ``batch_idx`` (N,), ``cls`` (N, 1), ``bboxes`` (N, 4) normalised cx, cy, w, h and
    ``keypoints`` (N, K, 3) normalised x, y and visibility."""
    images = batch["images"]
    height, width = images.shape[2:]
    scale = torch.tensor([width, height, width, height], dtype=torch.float32)
    x1, y1, x2, y2 = (batch["boxes"] / scale).unbind(-1)
    keypoints = batch["keypoints"].clone()
    keypoints[..., 0] /= width
    keypoints[..., 1] /= height
    return {
        "img": images,
        "batch_idx": batch["batch_idx"].float(),
        "cls": batch["classes"].float().view(-1, 1),
        "bboxes": torch.stack(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1), -1),
        "keypoints": keypoints,
    }


def optimiser(model: torch.nn.Module) -> torch.optim.Optimizer:
    """The optimiser every model gets: SGD with Nesterov momentum, yolopc's default settings."""
    config = TrainConfig()
    return torch.optim.SGD(model.parameters(), lr=config.lr0, momentum=config.momentum,
                           nesterov=True)


def training_step(name: str, batch: dict[str, Any]) -> tuple[torch.nn.Module, Step]:
    """The model ``name`` in training mode and a function that runs one step on ``batch``."""
    if is_peer(name):
        model = peer_model(name, train=True)
        inputs = ultralytics_batch(batch)

        def loss_of() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            loss, items = model.loss(inputs)
            return loss.sum(), items
    else:
        preset, _, path = name.partition(":")
        if path not in ("", MODULES):
            raise SystemExit(f"{name}: the only suffix is :{MODULES}")
        # channels-last, as yolopc's fit trains (Ultralytics' trainer keeps NCHW)
        model = our_model(preset).train().to(memory_format=torch.channels_last)
        images = batch["images"].contiguous(memory_format=torch.channels_last)
        config = TrainConfig()
        criterion = training_criterion(model, config.loss, config.imgsz)

        def loss_of() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            if path != MODULES:
                return criterion(model(images), batch)
            fused, common.can_fuse = common.can_fuse, lambda *_: False
            try:  # Conv then runs self.act(self.bn(y)), the modules one by one
                return criterion(model(images), batch)
            finally:
                common.can_fuse = fused

    optimizer = optimiser(model)

    def step() -> dict[str, float]:
        loss, items = loss_of()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), CLIP_NORM)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return {"loss": float(loss.detach()), **{k: float(v) for k, v in items.items()}}

    return model, step


def time_interleaved(steps: dict[str, Step], count: int, warmup: int
                     ) -> dict[str, tuple[list[float], dict[str, float]]]:
    """Per model, the seconds of each of ``count`` timed steps and its last loss items.

    The models take turns, one step each per round, so that load from other processes on the
    machine falls on all of them alike.
    """
    times: dict[str, list[float]] = {name: [] for name in steps}
    items: dict[str, dict[str, float]] = {}
    for i in range(warmup + count):
        for name, step in steps.items():
            start = time.perf_counter()
            items[name] = step()
            if i >= warmup:
                times[name].append(time.perf_counter() - start)
    return {name: (times[name], items[name]) for name in steps}


def peak_memory_mb(name: str, data: Path, args: argparse.Namespace) -> float:
    """Peak RSS (MiB) of a fresh process that loads the batch and runs a few steps."""
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    result = subprocess.run(
        [sys.executable, __file__, "--memory-child", name, str(data), "--imgsz", str(args.imgsz),
         "--batch", str(args.batch), "--threads", str(args.threads), "--seed", str(args.seed),
         "--memory-steps", str(args.memory_steps)],
        capture_output=True, text=True, env=env)
    if result.returncode != 0:
        raise RuntimeError(f"memory run of {name} failed:\n{result.stderr[-2000:]}")
    return float(result.stdout.strip().splitlines()[-1])


def memory_child(name: str, data: Path, args: argparse.Namespace) -> None:
    batch = training_batch(data, args.imgsz, args.batch, args.seed)
    _, step = training_step(name, batch)
    torch.set_num_threads(args.threads)
    for _ in range(args.memory_steps):
        step()
    print(own_peak_rss_mib())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(OURS))
    parser.add_argument("--peers", nargs="*", default=list(PEERS))
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--memory-steps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--images", type=int, default=32, help="synthetic dataset size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "train_speed.json")
    parser.add_argument("--memory-child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory_child:
        memory_child(args.memory_child[0], Path(args.memory_child[1]), args)
        return

    with tempfile.TemporaryDirectory(prefix="yolopc-train-speed-") as folder:
        data = make_dataset(Path(folder), args.images, args.seed)
        batch = training_batch(data, args.imgsz, args.batch, args.seed)
        shoots = len(batch["classes"])
        print(f"CPU, {args.threads} threads; batch {args.batch} x {args.imgsz} px from our loader "
              f"(mosaic on, {shoots} shoots); median of {args.steps} steps after {args.warmup} "
              f"warm-up; torch {torch.__version__}", flush=True)
        names = args.models + args.peers
        memory = {name: None if args.no_memory else peak_memory_mb(name, data, args)
                  for name in names}
        models, steps = {}, {}
        for name in names:
            models[name], steps[name] = training_step(name, batch)
        torch.set_num_threads(args.threads)
        timed = time_interleaved(steps, args.steps, args.warmup)
    print(f"{'model':<16} {'params M':>9} {'s/step':>8} {'min s':>7} {'img/s':>7} "
          f"{'peak MiB':>9}  loss")
    rows = []
    for name in names:
        times, items = timed[name]
        seconds = statistics.median(times)
        params = sum(p.numel() for p in models[name].parameters()) / 1e6
        rows.append({"model": name, "peer": is_peer(name), "params_m": round(params, 3),
                     "seconds_per_step": round(seconds, 4),
                     "min_seconds_per_step": round(min(times), 4),
                     "images_per_second": round(args.batch / seconds, 2),
                     "peak_rss_mib": None if memory[name] is None else round(memory[name], 1),
                     "step_seconds": [round(t, 4) for t in times],
                     "last_loss_items": {k: round(v, 5) for k, v in items.items()}})
        shown = "" if memory[name] is None else f"{memory[name]:.0f}"
        print(f"{name:<16} {params:>9.2f} {seconds:>8.3f} {min(times):>7.3f} "
              f"{args.batch / seconds:>7.1f} {shown:>9}  {items['loss']:.3g}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "threads": args.threads, "batch": args.batch, "imgsz": args.imgsz, "steps": args.steps,
        "warmup": args.warmup, "shoots_in_batch": shoots, "optimizer": "SGD nesterov",
        "torch": torch.__version__,
        "ultralytics": version("ultralytics"),
        "machine": platform.processor() or platform.machine(), "cpu": cpu_name(),
        "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
