"""What decoding JPEGs at a reduced scale costs in accuracy and saves in time, through the
predictor as ``yolopc predict`` runs it.

The predictor decodes a JPEG at least twice its input size at 1/2, 1/4 or 1/8 scale when it
does not keep the images (``keep_images=False``, ``yolopc predict`` without ``--save-img``);
with them it decodes every photo whole. Both ways are run over the photos of a split and
scored with yolopc's metrics against the split's labels (conf 0.001, like ``yolopc val``), and
the reading of one photo (decode and letterbox) is timed both ways.

    python benchmarks/reduced_decode.py --weights best.onnx --data DATA --split test

Prints a table and writes ``docs/results/reduced_decode.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from helpers import RESULTS
from helpers.peers import score_split

METRICS = ("box_AP50", "box_AP50_95", "pose_AP50", "APK", "NME")


def read_ms(path: Path, imgsz: int, reduced: bool, runs: int = 30) -> float:
    """Median milliseconds to read ``path`` and letterbox it to ``imgsz``."""
    from yolopc.data.imageio import read_image, read_image_at_least
    from yolopc.inference.predictor import letterbox_image

    def call() -> None:
        image = read_image_at_least(path, imgsz)[0] if reduced else read_image(path)
        letterbox_image(image, imgsz)

    times = []
    for _ in range(runs + 3):
        start = time.perf_counter()
        call()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times[3:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, required=True, help=".pt or .onnx")
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "reduced_decode.json")
    args = parser.parse_args()

    from yolopc.data.formats import load_dataset_yaml
    from yolopc.detections import Detections
    from yolopc.inference.predictor import Predictor, load_backend

    backend = load_backend(args.weights, threads=args.threads)
    images = sorted(p for p in load_dataset_yaml(args.data).image_dir(args.split).iterdir()
                    if p.is_file())
    if not images:
        raise SystemExit(f"{args.data}: no images in the {args.split} split")
    rows: list[dict[str, Any]] = []
    for label, keep in (("whole", True), ("reduced scale", False)):
        predictor = Predictor(backend, conf=0.001, max_det=300, batch=1, keep_images=keep)
        predictions = {}
        for result in predictor(images):
            predictions[Path(result.image).name] = Detections(
                classes=np.asarray(result.classes, np.int64),
                scores=np.asarray(result.scores, np.float64),
                boxes=np.asarray(result.boxes, np.float64),
                keypoints=np.asarray(result.keypoints, np.float64))
        metrics = score_split(predictions, args.data, args.split)
        rows.append({"decode": label, "read_letterbox_ms": round(
                         read_ms(images[0], backend.imgsz, not keep), 2),
                     **{m: round(float(metrics[m]), 4) for m in METRICS}})

    print(f"{args.weights} at {backend.imgsz} px on {args.data} {args.split} "
          f"({len(images)} photos; timing: {images[0].name})")
    print(f"{'decode':14s} {'read ms':>8s} " + " ".join(f"{m:>11s}" for m in METRICS))
    for row in rows:
        print(f"{row['decode']:14s} {row['read_letterbox_ms']:8.2f} "
              + " ".join(f"{row[m]:11.4f}" for m in METRICS))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"weights": str(args.weights), "data": str(args.data),
                                    "split": args.split, "imgsz": backend.imgsz,
                                    "photos": len(images), "rows": rows}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
