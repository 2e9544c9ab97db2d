"""The learning harness: how fast yolopc models learn, beside Ultralytics' nano pose models.

Every model trains on one converted folder with the same epochs, image size, batch, loader
workers and threads, on the CPU:

- yolopc presets with :func:`yolopc.engine.fit.fit` and the default ``TrainConfig``; each
  ``--variant "LABEL key=value ..."`` adds a run of every yolopc preset with those overrides;
- Ultralytics models from their YAML (random init) with their own defaults (the ``peers``
  extra). The dataset.yaml carries no ``kpt_oks_sigmas``, so their keypoint loss uses 1/6.

Per epoch it records, for every model: box AP50, pose AP50, APK and NME on the val split, all
from :mod:`yolopc.metrics` (for Ultralytics, its checkpoint of that epoch predicts val with its
own predictor); the wall time of the epoch (training and the trainer's own validation, not the
harness's scoring); the mean gradient norm before clipping per module group; the predictions
assigned per target at each level. Then the best checkpoint of each run is scored on the test
split by ``yolopc val`` (Ultralytics' predictions as a COCO results file through ``--gt`` /
``--predictions``, with ``--data`` for the split's depth maps, so that every model's picking
point is also measured in mm where the split has them).

    python benchmarks/learning.py --synth 240 --epochs 30 --imgsz 320 --batch 16
    python benchmarks/learning.py --data /data/tea/dataset.yaml --models yolo-pc-n \\
        --variant "sgd optimizer=SGD" --append
    python benchmarks/learning.py --data D --minutes 5 --models yolo-pc-n yolov8n-pose
    python benchmarks/learning.py --data D --models yolo-pc-n --no-default --append \
        --variant "levels3 model.num_levels=3 model.tower_depth=2"

A variant's ``model.KEY=VALUE`` changes the network's ``ModelConfig`` (the run starts from an
untrained checkpoint of that network); every other key is a ``TrainConfig`` setting.

Long schedules and larger inputs are the same command with more data and epochs, e.g.
``--synth 1200 --test-count 120 --epochs 150 --imgsz 640`` (``--augment 1600`` grows the
synthetic train split as the paper grows its 630 photos); with ``--resume`` a yolopc run that
was interrupted continues from its ``last.pt`` instead of starting again.

Besides the curves above, every epoch records the error of each keypoint
(``nme_per_keypoint/NAME``), the picking point's error in pixels (``picking_point_px/...``) and
the layout spread (``kpt_spread_ratio``: the spread of the predicted keypoints around their
box over that of the true ones; 0 is one mean layout for every shoot).

``--minutes M`` trains each model for about M minutes instead (``time_limit`` for yolopc,
``time`` for Ultralytics). Scoring a peer's epoch would eat into its budget, so Ultralytics
keeps a checkpoint of every epoch (``save_period=1``) and each is scored on val once the
budget is spent, then deleted (``--no-peer-curves``: none kept, no peer curves).
``--append`` keeps the runs of an earlier call in the JSON (same data and settings) and
replaces those with the same label, so a ladder can grow one run at a time.

Prints a table, writes ``--out`` (default ``docs/results/learning.json``) and
``learning_curves.png`` beside it: each metric against the epoch and against seconds, one line
per model.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from helpers import RESULTS, WORK, cpu_name, model_config, package_version
from helpers.peers import is_peer, offline_ultralytics, ultralytics_predictions
from yolopc.config import TrainConfig, parse_overrides
from yolopc.data.augment import augment_dataset, format_augment_report
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.formats import load_dataset_yaml
from yolopc.data.synth import synthesize
from yolopc.engine.fit import fit
from yolopc.engine.run_log import metric_columns
from yolopc.metrics import Detections, Evaluator, load_coco_ground_truth
from yolopc.metrics.coco_files import coco_results
from yolopc.models.checkpoint import checkpoint_dict, save_checkpoint
from yolopc.models.yolo_pose import YOLOPose

CONF, IOU, MAX_DET = 0.001, 0.65, 300
CURVES = ("box_AP50", "pose_AP50", "APK", "NME", "kpt_spread_ratio", "picking_point_px/median")
DETAIL_PREFIXES = ("nme_per_keypoint/", "picking_point_px/", "picking_point_mm/", "kpt_")
"""Per-epoch columns recorded beside ``CURVES``: the error of each keypoint, the picking point's
error in pixels (and mm with depth) and the layout spread."""
TEST_COLUMNS = ("box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95", "APK", "NME",
                "kpt_spread_ratio", "picking_point_px/median")
SETTINGS = ("data", "epochs", "imgsz", "batch", "workers", "threads", "seed", "minutes")
"""Settings that every run of one JSON shares (checked by ``--append``)."""


# --- data ------------------------------------------------------------------------------


def synthetic_dataset(folder: Path, images: int, size: tuple[int, int], seed: int,
                      test_count: int | None = None, augment: int = 0,
                      difficulty: str = "normal") -> Path:
    """``images`` synthetic scenes (of ``difficulty``), converted with a test hold-out of
    ``test_count`` scenes (default 12.5%) and 15% of the rest for val, the train split grown
    to ``augment`` images by the paper's offline augmentation when it is above 0 (the paper:
    630 originals to 1600); returns the dataset.yaml. Reused when it exists."""
    yaml_path = folder / "dataset" / "dataset.yaml"
    if yaml_path.exists():
        return yaml_path
    synthesize(folder / "labelme", images, seed=seed, size=size, difficulty=difficulty)
    split = ({"test_count": test_count} if test_count is not None else {"test_ratio": 0.125})
    report = convert_labelme(folder / "labelme", folder / "dataset",
                             ConvertOptions(val_ratio=0.15, seed=seed, **split), progress=False)
    print(f"dataset: {report.images} images, {report.shoots} shoots ({folder / 'dataset'})")
    if augment:
        grown = augment_dataset(folder / "dataset", augment, seed=seed, progress=False)
        print(format_augment_report(grown))
    return yaml_path


def split_ground_truth(data: Path, split: str) -> dict[str, Any]:
    """File name -> ``CocoImage`` of a split's COCO file."""
    info = load_dataset_yaml(data)
    return {image.file_name: image
            for image in load_coco_ground_truth(info.coco_path(split)).values()}


def score(predictions: dict[str, Detections], truth: dict[str, Any],
          sigmas: tuple[float, ...]) -> dict[str, Any]:
    """yolopc's metrics of ``predictions`` (file name -> detections) against ``truth``."""
    evaluator = Evaluator(sigmas=sigmas, max_detections=MAX_DET)
    for name, image in truth.items():
        evaluator.update(image.shoots, predictions.get(name, Detections()), image_id=name,
                         lighting=image.lighting)
    return evaluator.compute()


def epoch_record(columns: dict[str, Any]) -> dict[str, float | None]:
    """The per-epoch values the harness keeps, from flat metric columns (results.csv's, or
    :func:`~yolopc.engine.run_log.metric_columns` of the metrics): ``CURVES`` and every column
    under ``DETAIL_PREFIXES``."""
    keys = list(CURVES) + [k for k in columns if k.startswith(DETAIL_PREFIXES)
                           and k not in CURVES]
    return {key: _number(columns.get(key)) for key in keys}


def yolopc_val(arguments: list[str], folder: Path) -> dict[str, Any]:
    """Run ``yolopc val ARGUMENTS --json`` and return the metrics it prints."""
    command = [sys.executable, "-m", "yolopc.cli", "val", *arguments, "--json",
               "--project", str(folder.parent), "--name", folder.name]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# --- yolopc ----------------------------------------------------------------------------


def _number(text: str | float | None) -> float | None:
    return None if text in (None, "") else float(text)


def initial_weights(preset: str, changes: dict[str, Any], path: Path, seed: int) -> Path:
    """An untrained checkpoint of ``preset`` with ``changes`` to its ModelConfig (a topology
    variant: ``model.num_levels=3``), for ``fit`` to start from."""
    config = model_config(preset, changes)
    torch.manual_seed(seed)
    return save_checkpoint(path, checkpoint_dict(YOLOPose(config)))


def run_ours(preset: str, label: str, overrides: dict[str, Any], data: Path,
             args: argparse.Namespace, runs: Path) -> dict[str, Any]:
    """Train a yolopc preset with ``fit``; its epochs from results.csv, its test metrics from
    ``yolopc val``. Overrides named ``model.KEY`` change the network's ModelConfig."""
    folder = runs / "yolopc" / _folder_name(label)
    interrupted = folder / "weights" / "last.pt"
    resume = args.resume and interrupted.is_file()
    if not resume:
        shutil.rmtree(folder, ignore_errors=True)
    changes = {k.removeprefix("model."): v for k, v in overrides.items() if k.startswith("model.")}
    settings = {k: v for k, v in overrides.items() if not k.startswith("model.")}
    if changes and not resume:
        settings["weights"] = str(initial_weights(preset, changes, folder.with_name(
            folder.name + "_init.pt"), args.seed))
    config = TrainConfig(data=str(data), model=preset, epochs=args.epochs, imgsz=args.imgsz,
                         batch=args.batch, workers=args.workers, seed=args.seed,
                         project=str(folder.parent), name=folder.name, exist_ok=True,
                         patience=0, time_limit=args.minutes or 0.0)
    config = config.with_overrides(settings)
    if resume:  # the interrupted run's own settings come back from its checkpoint
        print(f"== resuming {label} from {interrupted}", flush=True)
        config = TrainConfig(resume=str(interrupted))
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    run = fit(config, progress=False)
    seconds = time.perf_counter() - started
    with (run / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    epochs, elapsed = [], 0.0
    for row in rows:
        elapsed += float(row["seconds"])
        epochs.append({
            "epoch": int(row["epoch"]), "epoch_seconds": float(row["seconds"]),
            "seconds": round(elapsed, 1), "loss": _number(row.get("train/loss")),
            **epoch_record(row),
            "grad": {k.removeprefix("grad/"): float(v) for k, v in row.items()
                     if k.startswith("grad/") and v != ""},
            "positives": {k.removeprefix("pos/"): float(v) for k, v in row.items()
                          if k.startswith("pos/") and v != ""},
        })
    best = run / "weights" / "best.pt"
    test = yolopc_val(["--weights", str(best), "--data", str(data), "--split", "test"],
                      runs / "val" / _folder_name(label))
    used = TrainConfig.load(run / "config.yaml")
    return {"label": label, "model": preset, "peer": False, "overrides": overrides,
            "recipe": {"optimizer": used.optimizer, "lr0": used.lr0},
            "train_seconds": round(seconds, 1), "weights": str(best), "epochs": epochs,
            "test": test}


# --- Ultralytics -----------------------------------------------------------------------


class PeerProbe:
    """Callbacks for an Ultralytics trainer that record what the harness reports per epoch:
    val metrics by yolopc's evaluator, epoch time without the probe's own work, gradient norms
    before clipping (by wrapping ``optimizer_step``) and positives per target per level (by
    wrapping the task-aligned assigner)."""

    def __init__(self, data: Path, args: argparse.Namespace, score_epochs: bool) -> None:
        self.args = args
        self.score_epochs = score_epochs
        self.val_images = load_dataset_yaml(data).image_dir("val")
        self.truth = split_ground_truth(data, "val")
        self.sigmas = load_dataset_yaml(data).eval_oks_sigmas
        self.epochs: list[dict[str, Any]] = []
        self.grad_sums: dict[str, float] = {}
        self.grad_steps = 0
        self.positive_sums: dict[str, float] = {}
        self.positive_batches = 0
        self.probe_seconds = 0.0
        self.total_probe_seconds = 0.0
        self.elapsed = 0.0

    def attach(self, model: Any) -> None:
        for event, method in (("on_train_start", self.on_train_start),
                              ("on_train_epoch_start", self.keep_threads),
                              ("on_train_batch_start", self.on_batch_start),
                              ("on_fit_epoch_end", self.on_fit_epoch_end)):
            model.add_callback(event, method)

    def keep_threads(self, _trainer: Any) -> None:
        torch.set_num_threads(self.args.threads)  # its CPU device selection drops to one

    def on_train_start(self, trainer: Any) -> None:
        self.keep_threads(trainer)
        step = trainer.optimizer_step
        layers = trainer.model.model

        def group_of(index: int) -> str:
            if index == 0:
                return "stem"
            return "head" if index == len(layers) - 1 else (
                "backbone" if index <= 9 else "neck")

        groups: dict[str, list[torch.nn.Parameter]] = {}
        for index, layer in enumerate(layers):
            groups.setdefault(group_of(index), []).extend(layer.parameters())

        def measured_step() -> None:
            squares = {name: sum(float(p.grad.float().pow(2).sum()) for p in params
                                 if p.grad is not None) for name, params in groups.items()}
            squares["total"] = sum(squares.values())
            for name, value in squares.items():
                self.grad_sums[name] = self.grad_sums.get(name, 0.0) + value ** 0.5
            self.grad_steps += 1
            step()

        trainer.optimizer_step = measured_step

    def on_batch_start(self, trainer: Any) -> None:
        criterion = getattr(trainer.model, "criterion", None)
        loss = getattr(criterion, "one2many", criterion)
        assigner = getattr(loss, "assigner", None)
        if assigner is None or getattr(assigner, "_probed", False):
            return
        strides = [int(s) for s in trainer.model.stride.tolist()]
        size = self.args.imgsz
        bounds = np.cumsum([0] + [(size // s) ** 2 for s in strides])
        forward = assigner.forward

        def counted(*inputs: Any, **extra: Any) -> Any:
            out = forward(*inputs, **extra)
            fg_mask, gt_idx, mask_gt = out[3], out[4], inputs[5]
            targets = max(int(mask_gt.sum()), 1)
            for level, stride in enumerate(strides):
                part = fg_mask[:, bounds[level]:bounds[level + 1]]
                key = f"P{int(np.log2(stride))}"
                self.positive_sums[key] = (self.positive_sums.get(key, 0.0)
                                           + float(part.sum()) / targets)
            self.positive_batches += 1
            del gt_idx
            return out

        assigner.forward = counted
        assigner._probed = True

    def on_fit_epoch_end(self, trainer: Any) -> None:
        if self.grad_steps == 0 or any(e["epoch"] == trainer.epoch for e in self.epochs):
            return  # called again after the final validation of best.pt
        started = time.perf_counter()
        epoch_seconds = float(trainer.epoch_time or 0.0) - self.probe_seconds
        self.elapsed += epoch_seconds
        record: dict[str, Any] = {
            "epoch": int(trainer.epoch), "epoch_seconds": round(epoch_seconds, 1),
            "seconds": round(self.elapsed, 1),
            "loss": float(sum(v for v in trainer.tloss.values())) if isinstance(
                trainer.tloss, dict) else None,
            "grad": {k: v / max(self.grad_steps, 1) for k, v in self.grad_sums.items()},
            "positives": {k: v / max(self.positive_batches, 1)
                          for k, v in self.positive_sums.items()},
        }
        if self.score_epochs:
            record.update(self.val_record(Path(trainer.last)))
        self.epochs.append(record)
        self.grad_sums, self.grad_steps = {}, 0
        self.positive_sums, self.positive_batches = {}, 0
        self.keep_threads(trainer)
        self.probe_seconds = time.perf_counter() - started
        self.total_probe_seconds += self.probe_seconds
        shown = "  ".join(f"{k} {record[k]:.4g}" for k in ("epoch", "seconds", *CURVES)
                          if record.get(k) is not None)
        print(f"{trainer.args.name}: {shown}", flush=True)

    def val_record(self, weights: Path) -> dict[str, float | None]:
        """The per-epoch curves (box and pose AP50, APK, NME, ...) of a checkpoint on val."""
        found = ultralytics_predictions(weights, self.val_images, self.args.imgsz)
        return epoch_record(metric_columns(score(found, self.truth, self.sigmas)))

    def score_saved_epochs(self, folder: Path) -> None:
        """After a time budget: score each epoch's checkpoint (``epoch{N}.pt`` in ``folder``,
        kept by ``save_period=1``) into that epoch's record, and delete it."""
        for record in tqdm(self.epochs, desc="scoring the epochs on val", unit="epoch"):
            weights = folder / f"epoch{record['epoch']}.pt"
            if weights.exists():
                record.update(self.val_record(weights))
                weights.unlink()


def run_peer(name: str, data: Path, args: argparse.Namespace, runs: Path) -> dict[str, Any]:
    """Train an Ultralytics model from its YAML with its defaults and score it as ours."""
    offline_ultralytics()
    from ultralytics import YOLO

    probe = PeerProbe(data, args, score_epochs=not args.minutes)
    model = YOLO(f"{name}.yaml", task="pose")
    probe.attach(model)
    budget = {"time": args.minutes / 60} if args.minutes else {}
    if args.minutes and not args.no_peer_curves:
        budget["save_period"] = 1  # every epoch's checkpoint, scored after the budget
    shutil.rmtree(runs / "ultralytics" / name, ignore_errors=True)
    started = time.perf_counter()
    model.train(data=str(data), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                workers=args.workers, device="cpu", plots=False, seed=args.seed,
                project=str(runs / "ultralytics"), name=name, exist_ok=True, verbose=False,
                **budget)
    seconds = time.perf_counter() - started - probe.total_probe_seconds
    trainer = model.trainer
    best = Path(trainer.best) if Path(trainer.best).exists() else Path(trainer.last)
    torch.set_num_threads(args.threads)
    if "save_period" in budget:
        probe.score_saved_epochs(best.parent)
    info = load_dataset_yaml(data)
    truth_path = info.coco_path("test")
    by_name = {image.file_name: image_id
               for image_id, image in load_coco_ground_truth(truth_path).items()}
    found = ultralytics_predictions(best, info.image_dir("test"), args.imgsz)
    results = runs / "ultralytics" / name / "test_predictions.json"
    results.write_text(json.dumps(coco_results(
        {by_name[file]: predictions for file, predictions in found.items()})))
    test = yolopc_val(["--gt", str(truth_path), "--predictions", str(results), "--data",
                       str(data), "--split", "test"], runs / "val" / name)
    return {"label": name, "model": name, "peer": True, "overrides": {},
            "recipe": {"optimizer": str(trainer.args.optimizer),
                       "lr0": float(trainer.args.lr0)},
            "train_seconds": round(seconds, 1), "weights": str(best), "epochs": probe.epochs,
            "test": test}


# --- report ----------------------------------------------------------------------------


def code_version() -> str | None:
    """The git commit of the yolopc source in use (``+`` when it has uncommitted changes)."""
    import yolopc

    folder = Path(yolopc.__file__).parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=folder,
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "."], cwd=folder,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+" if dirty else "")


def _folder_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _cell(value: float | None, key: str) -> str:
    if value is None or value == -1:
        return "-"
    return f"{value:.1f}" if key in ("APK", "picking_point_px/median") else f"{value:.3f}"


HEADINGS = {"kpt_spread_ratio": "spread", "picking_point_px/median": "pick px"}
"""Short table headings of long metric names."""


def table_cells(row: dict[str, Any]) -> list[str]:
    """The cells of one run: its test metrics, the best val box AP50 and its epoch, seconds
    per epoch, epochs, gradient norm at the first epoch (total and stem)."""
    epochs = row["epochs"]
    curve = [(e.get("box_AP50"), e["epoch"]) for e in epochs if e.get("box_AP50") is not None]
    best = max(curve) if curve else (None, None)
    per_epoch = sum(e["epoch_seconds"] for e in epochs) / max(len(epochs), 1)
    grad0 = epochs[0]["grad"] if epochs else {}
    test = metric_columns(row["test"])
    return ([row["label"]] + [_cell(test.get(c), c) for c in TEST_COLUMNS]
            + ["-" if best[0] is None else f"{best[0]:.3f}@{best[1]}", f"{per_epoch:.1f}",
               str(len(epochs)), f"{grad0.get('total', float('nan')):.3g}",
               f"{grad0.get('stem', float('nan')):.3g}"])


TABLE_HEAD = ["model", *(HEADINGS.get(c, c) for c in TEST_COLUMNS), "val AP50 max",
              "s/epoch", "epochs", "grad0 total", "grad0 stem"]


def format_table(rows: list[dict[str, Any]], markdown: bool = False) -> str:
    """The runs as an aligned text table, or a Markdown one."""
    cells = [table_cells(row) for row in rows]
    if markdown:
        lines = ["| " + " | ".join(TABLE_HEAD) + " |",
                 "|" + "---|" * len(TABLE_HEAD)]
        return "\n".join(lines + ["| " + " | ".join(c) + " |" for c in cells])
    widths = [max(len(r[i]) for r in [TABLE_HEAD, *cells]) for i in range(len(TABLE_HEAD))]
    return "\n".join(
        f"{r[0]:<{widths[0]}}  " + "  ".join(f"{v:>{w}}" for v, w in zip(r[1:], widths[1:]))
        for r in [TABLE_HEAD, *cells])


def plot_curves(rows: list[dict[str, Any]], path: Path) -> None:
    """Each metric of ``CURVES`` against the epoch (top) and the seconds (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, len(CURVES), figsize=(4 * len(CURVES), 6.5), squeeze=False)
    colours = plt.get_cmap("tab20").colors  # one colour per run up to 20, not the default 10
    for index, row in enumerate(rows):
        colour = colours[index % len(colours)]
        for column, key in enumerate(CURVES):
            points = [(e["epoch"], e["seconds"], e.get(key)) for e in row["epochs"]]
            points = [p for p in points if p[2] is not None and p[2] != -1]
            if not points:
                continue
            epochs, seconds, values = zip(*points)
            style = "--" if row["peer"] else "-"
            axes[0][column].plot(epochs, values, style, marker="o", markersize=2,
                                 color=colour, label=row["label"])
            axes[1][column].plot(seconds, values, style, marker="o", markersize=2,
                                 color=colour, label=row["label"])
    for column, key in enumerate(CURVES):
        for line, x_label in enumerate(("epoch", "seconds of training")):
            axis = axes[line][column]
            axis.set_title(f"val {key}", fontsize=9)
            axis.set_xlabel(x_label, fontsize=8)
            axis.tick_params(labelsize=7)
            axis.grid(alpha=0.3)
    if axes[0][0].get_legend_handles_labels()[0]:  # a peer under a time limit has no curve
        axes[0][0].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _variants(texts: list[str]) -> list[tuple[str, dict[str, Any]]]:
    """``["adamw optimizer=AdamW lr0=0.002"]`` -> ``[("adamw", {...})]``; a variant without a
    label is named by its overrides."""
    variants = []
    for text in texts:
        words = text.split()
        label = words[0] if words and "=" not in words[0] else " ".join(words)
        settings = words[1:] if words and "=" not in words[0] else words
        stray = [w for w in settings if "=" not in w]
        if stray:
            raise SystemExit(f"--variant {text!r}: {stray} are not key=value (the label is one "
                             f"word, {label!r}; write e.g. '{label}-seed1 seed=1')")
        variants.append((label, parse_overrides(settings)))
    return variants


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a converted dataset.yaml (or --synth)")
    parser.add_argument("--synth", type=int, metavar="N",
                        help="make a synthetic dataset of N scenes in --work (reused)")
    parser.add_argument("--size", type=int, nargs=2, default=[640, 480], metavar=("W", "H"),
                        help="size of the synthetic scenes (default 640 480)")
    parser.add_argument("--difficulty", choices=("easy", "normal", "hard"), default="normal",
                        help="of the synthetic scenes (default normal)")
    parser.add_argument("--test-count", type=int, metavar="N",
                        help="synthetic scenes held out for test (default 12.5%%)")
    parser.add_argument("--augment", type=int, default=0, metavar="N",
                        help="grow the synthetic train split to N images with the paper's "
                             "offline augmentation")
    parser.add_argument("--models", nargs="+", default=["yolo-pc-n", "yolov8n-pose",
                                                        "yolo26n-pose"])
    parser.add_argument("--variant", action="append", default=[],
                        metavar='"LABEL KEY=VALUE ..."',
                        help="TrainConfig overrides for another run of each yolopc preset")
    parser.add_argument("--no-default", action="store_true",
                        help="run only the --variant runs of the yolopc presets")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--minutes", type=float, default=0.0,
                        help="train each model for about this long instead of --epochs")
    parser.add_argument("--no-peer-curves", action="store_true",
                        help="with --minutes, do not keep and score the peers' epochs")
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--workers", type=int, default=0, help="loader workers, every trainer")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=WORK / "learning")
    parser.add_argument("--out", type=Path, default=RESULTS / "learning.json")
    parser.add_argument("--append", action="store_true",
                        help="keep the runs already in --out (same data and settings)")
    parser.add_argument("--resume", action="store_true",
                        help="a yolopc run interrupted in --work continues from its last.pt "
                             "(long schedules); the others start afresh")
    parser.add_argument("--report", action="store_true",
                        help="train nothing: print the table of --out and redraw its curves")
    parser.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    args = parser.parse_args()
    if args.report:
        rows = json.loads(args.out.read_text())["rows"]
        print(format_table(rows, args.markdown))
        plot_curves(rows, args.out.with_name(f"{args.out.stem}_curves.png"))
        return
    if (args.data is None) == (args.synth is None):
        parser.error("give --data or --synth")
    peers = [name for name in args.models if is_peer(name)]
    if peers and package_version("ultralytics") is None:  # before anything trains
        parser.error(f"--models names {', '.join(peers)}, but Ultralytics is not installed: "
                     'pip install -e ".[peers]", or leave the peers out')
    if args.minutes:
        # the cap the time limit shortens, as in yolopc demo; optimizer=auto counts its steps
        # from it (below 10,000: AdamW), for yolopc and Ultralytics alike
        args.epochs = 300
    torch.set_num_threads(args.threads)
    data = (args.data.resolve() if args.data else
            synthetic_dataset(args.work / "data", args.synth, tuple(args.size), args.seed,
                              args.test_count, args.augment, args.difficulty))
    if data.is_dir():
        data = data / "dataset.yaml"
    settings = {"data": str(data), "epochs": args.epochs, "imgsz": args.imgsz,
                "batch": args.batch, "workers": args.workers, "threads": args.threads,
                "seed": args.seed, "minutes": args.minutes}

    rows: list[dict[str, Any]] = []
    if args.append and args.out.exists():
        earlier = json.loads(args.out.read_text())
        differs = {k: (earlier["settings"].get(k), v) for k, v in settings.items()
                   if earlier["settings"].get(k) != v}
        if differs:
            parser.error(f"--append: {args.out} was made with other settings: {differs}")
        rows = earlier["rows"]

    variants = ([] if args.no_default else [("", {})]) + _variants(args.variant)
    plan = [(name, label, overrides) for name in args.models if not is_peer(name)
            for label, overrides in variants]
    plan += [(name, "", {}) for name in args.models if is_peer(name)]
    runs = args.work / "runs"
    for name, label, overrides in plan:
        label = f"{name} {label}".strip() if label else name
        print(f"== training {label}", flush=True)
        row = (run_peer(name, data, args, runs) if is_peer(name)
               else run_ours(name, label, overrides, data, args, runs))
        row["code"] = code_version()
        if any(r["label"] == label for r in rows):
            print(f"== {label} replaces the earlier run of that label in {args.out}", flush=True)
        rows = [r for r in rows if r["label"] != label] + [row]
        test = metric_columns(row["test"])
        print(f"== {label}: {row['train_seconds']:.0f} s; test " + ", ".join(
            f"{key} {_cell(test.get(key), key)}" for key in TEST_COLUMNS), flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({
            "settings": settings, "split": "test", "conf": CONF, "iou": IOU,
            "max_det": MAX_DET, "torch": torch.__version__,
            "ultralytics": package_version("ultralytics"),
            "machine": platform.processor() or platform.machine(), "cpu": cpu_name(),
            "rows": rows}, indent=1))

    test = rows[0]["test"] if rows else {}
    print(f"\n{data}: test split {test.get('images')} images / {test.get('instances')} shoots; "
          + (f"about {args.minutes:g} minutes each" if args.minutes else
             f"{args.epochs} epochs") + f" at {args.imgsz} px, batch {args.batch}, "
          f"{args.threads} threads, {args.workers} loader workers; scored by yolopc val "
          f"(OKS sigma 0.05)")
    print(format_table(rows, args.markdown))
    curves = args.out.with_name(f"{args.out.stem}_curves.png")
    plot_curves(rows, curves)
    print(f"wrote {args.out} and {curves}")


if __name__ == "__main__":
    main()
