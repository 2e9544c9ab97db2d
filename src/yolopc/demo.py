"""``yolopc demo``: the whole pipeline on synthetic tea scenes, offline, in a few minutes of CPU.

synthesise Labelme scenes -> convert (test hold-out, 9:1 train/val) -> augment the train split
as the paper does -> train ``yolo-pc-n`` for a time budget -> evaluate on the test split ->
predict, with depth maps and camera intrinsics, on scenes the model has never seen.
Everything lands in one folder::

    OUT/labelme/        synthetic photos with Labelme JSON, depth maps, camera.json
    OUT/dataset/        the converted, augmented dataset
    OUT/train/          results.csv, results.png, weights/best.pt
    OUT/metrics.json    test-split metrics
    OUT/holdout/        unseen scenes (with depth maps and camera.json)
    OUT/predictions/    annotated images and one prediction JSON per image
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from yolopc.api import YOLOPC
from yolopc.config import TrainConfig
from yolopc.data.analyze import analyze_dataset, format_summary
from yolopc.data.augment import augment_dataset, format_augment_report
from yolopc.data.convert import ConvertOptions, convert_labelme, format_report
from yolopc.data.depth_maps import read_camera
from yolopc.data.synth import synthesize
from yolopc.demo_options import DemoOptions
from yolopc.engine.fit import fit
from yolopc.inference.predictor import Predictor, TorchBackend
from yolopc.inference.results import Results
from yolopc.inference.writer import PredictionWriter
from yolopc.metrics.breakdown import format_metrics, metrics_for_json
from yolopc.weights import SCRATCH

HOLDOUT_SEED_OFFSET = 10_000
"""Held-out scenes use seeds far from the training scenes'."""


def train_config(options: DemoOptions, data: Path) -> TrainConfig:
    """``yolopc train``'s defaults with a time budget: the epoch count follows the minutes, so
    the learning-rate schedule still runs to its end. The batch is not accumulated
    (``nbs`` = batch): a short budget gets one optimiser step per batch."""
    return TrainConfig(
        data=str(data), model="yolo-pc-n", epochs=300, imgsz=options.imgsz, batch=options.batch,
        nbs=options.batch, workers=options.workers, seed=options.seed, project=str(options.out),
        name="train", exist_ok=True, patience=0, time_limit=options.minutes,
        weights=options.weights)


def describe(result: Results) -> str:
    """One line about an image's predictions: counts per grade and the first few angles."""
    records = result.shoot_records()
    bud2 = sum(r["class_id"] for r in records)
    angles = [f"{r['pose']['overall_angle_deg']:+.0f}" for r in records
              if r["pose"]["overall_angle_deg"] is not None]
    picks = sum(r["picking_point_3d_mm"] is not None for r in records)
    shown = ", ".join(angles[:5]) + (", ..." if len(angles) > 5 else "")
    return (f"{len(records)} shoots ({len(records) - bud2} Bud1, {bud2} Bud2), overall angles "
            f"[{shown}] deg, {picks} picking points in 3D")


def run_demo(options: DemoOptions) -> dict[str, Path]:
    """Run every step, printing as it goes; returns the paths of what it left behind."""
    out = options.out
    labelme_dir, dataset_dir, holdout_dir = out / "labelme", out / "dataset", out / "holdout"
    for folder in (labelme_dir, holdout_dir, out / "predictions", out / "train"):
        shutil.rmtree(folder, ignore_errors=True)

    print(f"[1/6] synth: {options.images} scenes into {labelme_dir}")
    synthesize(labelme_dir, options.images, seed=options.seed, size=options.size,
               difficulty=options.difficulty, progress=options.progress)
    print(f"[2/6] convert: {labelme_dir} -> {dataset_dir}")
    report = convert_labelme(labelme_dir, dataset_dir,
                             ConvertOptions(seed=options.seed, overwrite=True))
    print(format_report(report))
    train = report.images.get("train", 0)
    print(f"[3/6] augment: train split {train} -> {2 * train} images (the paper's six methods)")
    print(format_augment_report(augment_dataset(dataset_dir, 2 * train, seed=options.seed,
                                                progress=options.progress)))
    print(format_summary(analyze_dataset(dataset_dir)))

    scratch = not options.weights or options.weights.lower() in SCRATCH
    start = ", from scratch" if scratch else f", starting from the weights {options.weights}"
    print(f"[4/6] train: yolo-pc-n for about {options.minutes:g} minutes{start}")
    run = fit(train_config(options, dataset_dir / "dataset.yaml"), progress=options.progress)
    best = run / "weights" / "best.pt"
    model = YOLOPC.load(best)

    print("[5/6] evaluate: test split")
    metrics = model.val(dataset_dir / "dataset.yaml", "test", batch=options.batch,
                        workers=0, progress=options.progress)
    print(format_metrics(metrics))
    metrics_path = out / "metrics.json"
    metrics_path.write_text(json.dumps(metrics_for_json(metrics), indent=1))

    print(f"[6/6] predict: {options.holdout} unseen scenes with depth maps")
    synthesize(holdout_dir, options.holdout, seed=options.seed + HOLDOUT_SEED_OFFSET,
               size=options.size, difficulty=options.difficulty, progress=False)
    predictor = Predictor(TorchBackend(model.model, model.imgsz), conf=0.25)
    images = sorted(p for p in holdout_dir.glob("*.jpg"))
    found = 0
    with PredictionWriter(out / "predictions", save_json=True, save_img=True) as writer:
        for result in predictor.stream(images, depth=holdout_dir,
                                       camera=read_camera(holdout_dir / "camera.json")):
            writer.write(result)
            found += len(result)
            print(f"  {Path(result.image).name}: {describe(result)}")
    if found == 0:
        print(f"  no shoot reached confidence {predictor.conf} after {options.minutes:g} "
              "minutes of training: train longer (--minutes) or on a GPU, and watch box_AP50 "
              "in results.png")
    paths = {"annotated images": out / "predictions", "prediction JSON": out / "predictions",
             "training curves": run / "results.png", "weights": best, "metrics": metrics_path}
    print("\nwhere things are:")
    for what, path in paths.items():
        print(f"  {what:18s} {path}")
    return paths
