"""Box and pose accuracy of yolopc presets beside Ultralytics pose models, all scored by yolopc.

Every model trains on the same synthetic dataset (``yolopc.data.synth``, converted with a test
hold-out) for the same epochs, image size and batch, on the CPU:

- yolopc presets with :func:`yolopc.engine.fit.fit` and the default ``TrainConfig`` (SGD,
  YOLOv7-pose gains, mosaic); each ``--variant "key=value ..."`` trains another run of every
  yolopc preset with those ``TrainConfig`` overrides, reported as a row of its own;
- Ultralytics models from their YAML (random init, no weights) with ``YOLO(yaml).train(...)``
  and Ultralytics' own defaults (``optimizer=auto``, its loss gains, ``close_mosaic=10``). The
  dataset.yaml carries no ``kpt_oks_sigmas``, so its keypoint loss uses its default, 1/6 per slot.

Then the best checkpoint of every run predicts the test split (``conf=0.001``, ``iou=0.65``,
``max_det=300``, each model's own letterboxing at the training size), its detections are mapped
to the original pixels, and :class:`yolopc.metrics.Evaluator` scores all of them against the
split's COCO file, with the dataset's ``eval_oks_sigmas`` (docs/design.md section 4). The scenes are
cartoons of tea bushes: the numbers compare the trainers, not what either would reach on photos.

    python benchmarks/accuracy.py                      # 300 images, 30 epochs, 320 px (hours)
    python benchmarks/accuracy.py --quick              # 40 images, 3 epochs, 192 px: end to end
    python benchmarks/accuracy.py --images 150 --epochs 15 --imgsz 256 \\
        --variant kpt_l1_weight=0.5

Prints a table and writes ``benchmarks/results/accuracy.json`` (``accuracy_quick.json`` with
``--quick``); the dataset and the run folders go to ``--work`` (default
``benchmarks/results/accuracy/``), whose ``data`` and ``runs`` folders are emptied at the start.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import torch

from peers import PEERS, is_peer, offline_ultralytics, score_split, ultralytics_predictions
from yolopc import YOLOPC
from yolopc.config import TrainConfig, parse_overrides
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.formats import load_dataset_yaml
from yolopc.data.synth import synthesize
from yolopc.engine.evaluate import predict_batches
from yolopc.engine.fit import fit
from yolopc.metrics import Predictions

OURS = ("yolo-pc-n",)
DEFAULT_PEERS = ("yolov8n-pose", "yolo26n-pose")
RESULTS = Path(__file__).resolve().parent / "results"
SPLIT = "test"
CONF, IOU, MAX_DET = 0.001, 0.65, 300
MAX_STRIDE = 64
"""yolopc presets have four levels, strides 8 to 64: the image size must be a multiple of 64."""
COLUMNS = ("box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95", "APK", "NME")


def make_dataset(folder: Path, images: int, size: tuple[int, int], seed: int,
                 test_ratio: float, val_ratio: float) -> Path:
    """Synthesise ``images`` photos of ``size`` (w, h) and convert them with a test hold-out of
    ``test_ratio``, the rest split ``val_ratio`` to val; returns the dataset.yaml."""
    synthesize(folder / "labelme", images, seed=seed, size=size, difficulty="normal")
    report = convert_labelme(folder / "labelme", folder / "dataset",
                             ConvertOptions(test_ratio=test_ratio, val_ratio=val_ratio, seed=seed),
                             progress=False)
    print(f"dataset: {report.images} images, {report.shoots} shoots ({folder / 'dataset'})")
    return folder / "dataset" / "dataset.yaml"


def train_ours(name: str, data: Path, args: argparse.Namespace, overrides: dict[str, Any],
               runs: Path, label: str) -> tuple[Path, dict[str, Any]]:
    """Train a yolopc preset with ``fit``; returns its best checkpoint and the settings used."""
    config = TrainConfig(data=str(data), model=name, epochs=args.epochs, imgsz=args.imgsz,
                         batch=args.batch, workers=args.workers, seed=args.seed,
                         project=str(runs / "yolopc"), name=label, exist_ok=True)
    config = config.with_overrides(overrides)
    torch.set_num_threads(args.threads)
    run = fit(config, progress=False)
    best = run / "weights" / "best.pt"
    return (best if best.exists() else run / "weights" / "last.pt"), {
        "optimizer": config.optimizer, "lr0": config.lr0, "overrides": overrides}


def train_peer(name: str, data: Path, args: argparse.Namespace,
               runs: Path) -> tuple[Path, dict[str, Any]]:
    """Train an Ultralytics model from its YAML with its defaults; returns its best checkpoint."""
    offline_ultralytics()
    from ultralytics import YOLO

    def keep_threads(_trainer: Any) -> None:
        torch.set_num_threads(args.threads)  # its CPU device selection drops to one thread

    reported = set()

    def report(trainer: Any) -> None:
        shown = {k.split("/")[-1]: round(float(v), 4) for k, v in trainer.metrics.items()
                 if k.startswith("metrics/mAP50")}
        when = "best.pt" if trainer.epoch in reported else f"epoch {trainer.epoch}"
        reported.add(trainer.epoch)
        print(f"{name} {when}: its own val metrics {shown}", flush=True)

    model = YOLO(f"{name}.yaml", task="pose")
    model.add_callback("on_train_start", keep_threads)
    model.add_callback("on_train_epoch_start", keep_threads)
    model.add_callback("on_fit_epoch_end", report)
    model.train(data=str(data), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                workers=args.workers, device="cpu", plots=False, seed=args.seed,
                project=str(runs / "ultralytics"), name=name, exist_ok=True, verbose=False)
    trainer = model.trainer
    best = Path(trainer.best)
    return (best if best.exists() else Path(trainer.last)), {
        "optimizer": str(trainer.args.optimizer), "lr0": float(trainer.args.lr0)}


def _as_predictions(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
                    keypoints: np.ndarray) -> Predictions:
    return Predictions(classes=classes.astype(np.int64).reshape(-1),
                       scores=scores.astype(np.float64).reshape(-1),
                       boxes=boxes.astype(np.float64).reshape(-1, 4),
                       keypoints=keypoints.astype(np.float64).reshape(-1, 6, 3))


def predict_ours(weights: Path, data: Path, batch: int) -> dict[str, Predictions]:
    """File name -> detections in original pixels, for every image of the test split."""
    model = YOLOPC.load(weights)
    loader = build_dataloader(TeaShootDataset(data, SPLIT, model.imgsz), batch)
    found = {}
    for images, detections in predict_batches(model.model, loader, torch.device("cpu"),
                                              CONF, IOU, MAX_DET, progress=False):
        for path, d in zip(images["paths"], detections):
            found[Path(path).name] = _as_predictions(
                d.boxes.numpy(), d.scores.numpy(), d.classes.numpy(), d.keypoints.numpy())
    return found


def predict_peer(weights: Path, data: Path, imgsz: int) -> dict[str, Predictions]:
    """File name -> an Ultralytics checkpoint's detections (original pixels) on the test split."""
    offline_ultralytics()
    return ultralytics_predictions(weights, load_dataset_yaml(data).image_dir(SPLIT), imgsz,
                                   CONF, IOU, MAX_DET)


def score(predictions: dict[str, Predictions], data: Path) -> dict[str, Any]:
    """yolopc's metrics of ``predictions`` against the test split's COCO file."""
    return score_split(predictions, data, SPLIT)


def _label(name: str, overrides: dict[str, Any]) -> str:
    return name if not overrides else name + " [" + " ".join(
        f"{k}={v}" for k, v in overrides.items()) + "]"


def _folder_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_"
                   for c in label.replace(" [", "__").rstrip("]"))


def _cell(value: float, key: str) -> str:
    if value == -1:
        return "-"
    return f"{value:.1f}" if key == "APK" else f"{value:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(OURS + DEFAULT_PEERS),
                        help=f"yolopc presets and Ultralytics models (e.g. {', '.join(PEERS)})")
    parser.add_argument("--images", type=int, default=300)
    parser.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"),
                        help="size of the synthetic photos")
    parser.add_argument("--test-ratio", type=float, default=0.15)
    parser.add_argument("--val-ratio", type=float, default=0.1)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--workers", type=int, default=0, help="loader workers, every trainer")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variant", action="append", default=[], metavar='"KEY=VALUE ..."',
                        help="TrainConfig overrides for another run of each yolopc preset")
    parser.add_argument("--quick", action="store_true", help="40 images, 3 epochs, 192 px")
    parser.add_argument("--work", type=Path, default=RESULTS / "accuracy")
    parser.add_argument("--out", type=Path, help="default: results/accuracy.json, or "
                        "accuracy_quick.json with --quick")
    args = parser.parse_args()
    if args.quick:
        args.images, args.epochs, args.imgsz = 40, 3, 192
    args.out = args.out or RESULTS / ("accuracy_quick.json" if args.quick else "accuracy.json")
    if args.imgsz % MAX_STRIDE:
        parser.error(f"--imgsz {args.imgsz}: yolopc needs a multiple of {MAX_STRIDE}")
    variants = [{}] + [parse_overrides(v.split()) for v in args.variant]
    torch.set_num_threads(args.threads)

    for sub in ("data", "runs"):
        shutil.rmtree(args.work / sub, ignore_errors=True)
    data = make_dataset(args.work / "data", args.images, tuple(args.size), args.seed,
                        args.test_ratio, args.val_ratio)
    runs = args.work / "runs"
    plan = [(name, overrides) for name in args.models if not is_peer(name)
            for overrides in variants] + [(name, {}) for name in args.models if is_peer(name)]

    rows = []
    for name, overrides in plan:
        label = _label(name, overrides)
        print(f"== training {label}", flush=True)
        started = time.perf_counter()
        if is_peer(name):
            weights, settings = train_peer(name, data, args, runs)
        else:
            weights, settings = train_ours(name, data, args, overrides, runs,
                                           _folder_name(label))
        train_seconds = time.perf_counter() - started
        torch.set_num_threads(args.threads)
        predictions = (predict_peer(weights, data, args.imgsz) if is_peer(name)
                       else predict_ours(weights, data, args.batch))
        metrics = score(predictions, data)
        rows.append({"model": label, "preset": name, "peer": is_peer(name), **settings,
                     "train_seconds": round(train_seconds, 1), "weights": str(weights),
                     **{key: metrics[key] for key in COLUMNS}, "metrics": metrics})
        print(f"== {label}: trained in {train_seconds:.0f} s; " + ", ".join(
            f"{key} {_cell(metrics[key], key)}" for key in COLUMNS), flush=True)

    width = max(len(row["model"]) for row in rows)
    print(f"\n{args.images} synthetic images ({args.size[0]}x{args.size[1]}), test split "
          f"{rows[0]['metrics']['images']} images / {rows[0]['metrics']['instances']} shoots; "
          f"{args.epochs} epochs at {args.imgsz} px, batch {args.batch}, CPU, {args.threads} "
          f"threads; scored by yolopc.metrics (eval OKS sigma 0.05)")
    print(f"{'model':<{width}}  " + "  ".join(f"{c:>12}" for c in COLUMNS) + f"  {'train s':>8}")
    for row in rows:
        print(f"{row['model']:<{width}}  " + "  ".join(
            f"{_cell(row[c], c):>12}" for c in COLUMNS) + f"  {row['train_seconds']:>8.0f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "images": args.images, "size": args.size, "test_ratio": args.test_ratio,
        "val_ratio": args.val_ratio, "epochs": args.epochs, "imgsz": args.imgsz,
        "batch": args.batch, "threads": args.threads, "seed": args.seed, "split": SPLIT,
        "conf": CONF, "iou": IOU, "max_det": MAX_DET, "quick": args.quick,
        "torch": torch.__version__, "ultralytics": version("ultralytics"),
        "machine": platform.processor() or platform.machine(), "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
