"""Training loader throughput: images per second with online augmentation, 0 and 2 workers.

    python benchmarks/loader_speed.py                 # builds a small synthetic dataset
    python benchmarks/loader_speed.py --data PATH     # or measures a converted dataset

Prints a table and writes ``docs/results/loader.json``. There is no peer beside it: it
measures yolopc's own ``TeaShootDataset`` + ``build_dataloader`` (mosaic, affine, HSV, flip),
the CPU-side cost that a GPU training step waits on.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from helpers import RESULTS as RESULTS_DIR
from yolopc import schema
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.formats import Shoots, format_yolo_rows, write_dataset_yaml
from yolopc.data.imageio import write_image

RESULTS = RESULTS_DIR / "loader.json"


def make_dataset(root: Path, images: int, width: int, height: int, seed: int = 0) -> Path:
    """``images`` JPEG photos of smooth noise, each with 8-16 random shoots, as a train split."""
    rng = np.random.default_rng(seed)
    for index in range(images):
        small = rng.integers(0, 255, (height // 16, width // 16, 3), dtype=np.uint8)
        image = cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
        image = cv2.add(image, rng.integers(0, 24, image.shape, dtype=np.uint8))
        write_image(root / "images" / "train" / f"{index:04d}.jpg", image, jpeg_quality=90)
        label = root / "labels" / "train" / f"{index:04d}.txt"
        label.parent.mkdir(parents=True, exist_ok=True)
        label.write_text(format_yolo_rows(random_shoots(rng, width, height), width, height))
    return write_dataset_yaml(root, schema.DEFAULT_EVAL_OKS_SIGMAS)


def random_shoots(rng: np.random.Generator, width: int, height: int) -> Shoots:
    """8-16 tall boxes with every keypoint the class owns, somewhere inside the box."""
    classes, boxes, keypoints = [], [], []
    for _ in range(int(rng.integers(8, 17))):
        class_id = int(rng.integers(0, schema.NUM_CLASSES))
        w, h = rng.uniform(0.04, 0.1) * width, rng.uniform(0.1, 0.25) * height
        x1, y1 = rng.uniform(0, width - w), rng.uniform(0, height - h)
        kpts = np.zeros((schema.NUM_KEYPOINTS, 3))
        for slot, owned in enumerate(schema.CLASS_KEYPOINT_MASK[class_id]):
            if owned:
                kpts[slot] = (x1 + rng.uniform(0, w), y1 + rng.uniform(0, h), schema.VISIBLE)
        classes.append(class_id)
        boxes.append([x1, y1, x1 + w, y1 + h])
        keypoints.append(kpts)
    return Shoots.stack(classes, boxes, keypoints, [None] * len(classes))


def images_per_second(
    data: Path, workers: int, augment: bool, cache: bool, imgsz: int, batch: int, batches: int
) -> float:
    """Throughput over up to ``batches`` batches, after one batch of warm-up (worker start-up)."""
    dataset = TeaShootDataset(
        data, split="train", imgsz=imgsz, augment=augment, cache=cache, seed=0
    )
    loader = build_dataloader(dataset, batch_size=batch, shuffle=True, workers=workers, seed=0)
    iterator = iter(loader)
    next(iterator)
    seen, start = 0, time.perf_counter()
    for loaded in itertools.islice(iterator, batches):
        seen += len(loaded["images"])
    return seen / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="dataset.yaml or its folder (default: synthetic)")
    parser.add_argument("--images", type=int, default=64, help="synthetic images")
    parser.add_argument("--width", type=int, default=1280, help="synthetic image width")
    parser.add_argument("--height", type=int, default=960, help="synthetic image height")
    parser.add_argument("--imgsz", type=int, default=640)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--batches", type=int, default=7, help="timed batches per setting")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as scratch:
        data = args.data or make_dataset(Path(scratch), args.images, args.width, args.height)
        rows = []
        for augment, cache in ((True, False), (True, True), (False, False)):
            for workers in (0, 2):
                speed = images_per_second(
                    data, workers, augment, cache, args.imgsz, args.batch, args.batches
                )
                rows.append(
                    {"augment": augment, "cache": cache, "workers": workers, "images_per_s": speed}
                )

    print(f"loader throughput, imgsz {args.imgsz}, batch {args.batch}, {os.cpu_count()} CPUs")
    print(f"{'augment':>8}  {'cache':>6}  {'workers':>7}  {'images/s':>9}")
    for row in rows:
        augment, cache = ("on" if row[key] else "off" for key in ("augment", "cache"))
        print(f"{augment:>8}  {cache:>6}  {row['workers']:>7}  {row['images_per_s']:>9.1f}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "benchmark": "loader",
        "data": str(args.data) if args.data else f"synthetic {args.images} x "
        f"{args.width}x{args.height} JPEG",
        "imgsz": args.imgsz,
        "batch": args.batch,
        "timed_batches": args.batches,
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "results": rows,
    }
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
