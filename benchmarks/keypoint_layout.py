"""Do a model's keypoints follow each shoot, or shrink toward the middle of its box?

For every test shoot matched by a detection of its grade (IoU >= 0.5, confidence >= ``--conf``;
the pairs APK and NME score), each
labelled keypoint's distance from the true box's centre, predicted over true (1: the layout's
scale is right; below 1: the prediction hedges toward the centre), and its error over
``sqrt(w * h)``, by tercile of shoot size and by keypoint.

    python benchmarks/keypoint_layout.py --weights best.pt --data dataset.yaml [--split test]

Prints two tables and writes ``--out`` (default ``docs/results/keypoint_layout.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from helpers import RESULTS
from yolopc import schema
from yolopc.api import YOLOPC
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.engine.evaluate import coco_ground_truth, predict_batches
from yolopc.metrics.matching import box_iou

NEAR_CENTRE_PX = 3.0
"""Keypoints closer than this to the box centre are left out (their ratio means nothing)."""


def matched_keypoints(weights: Path, data: Path, split: str, conf: float,
                      imgsz: int | None) -> np.ndarray:
    """(P, 4) rows ``(shoot size px, slot, predicted / true distance from centre, error /
    size)`` of every labelled keypoint of every matched shoot."""
    model = YOLOPC.load(weights)
    dataset = TeaShootDataset(data, split, imgsz or model.imgsz)
    truth = coco_ground_truth(dataset)
    if truth is None:
        raise SystemExit(f"{data}: the {split} split has no COCO file")
    rows = []
    batches = predict_batches(model.model, build_dataloader(dataset, 16, workers=0),
                              torch.device("cpu"), conf=conf, progress=False)
    for batch, detections in batches:
        for path, found in zip(batch["paths"], detections):
            shoots = truth[Path(path).name].shoots
            if len(found) == 0 or len(shoots.classes) == 0:
                continue
            iou = box_iou(found.boxes, shoots.boxes)
            same_grade = found.classes[:, None] == shoots.classes[None, :]
            iou = np.where(same_grade, iou, 0.0)
            for g, (box, keypoints) in enumerate(zip(shoots.boxes, shoots.keypoints)):
                best = int(iou[:, g].argmax())
                if iou[best, g] < 0.5:
                    continue
                centre = (box[:2] + box[2:]) / 2
                size = float(np.sqrt((box[2] - box[0]) * (box[3] - box[1])))
                predicted = found.keypoints[best, :, :2]
                owned = schema.CLASS_KEYPOINT_MASK[int(shoots.classes[g])]
                for slot in range(schema.NUM_KEYPOINTS):
                    if not owned[slot] or keypoints[slot, 2] <= 0:
                        continue
                    true_distance = float(np.linalg.norm(keypoints[slot, :2] - centre))
                    if true_distance < NEAR_CENTRE_PX:
                        continue
                    rows.append((size, slot,
                                 float(np.linalg.norm(predicted[slot] - centre)) / true_distance,
                                 float(np.linalg.norm(predicted[slot] - keypoints[slot, :2]))
                                 / size))
    return np.asarray(rows, np.float64).reshape(-1, 4)


def summary(rows: np.ndarray) -> dict:
    """Median distance ratio and mean error by size tercile and by keypoint."""
    edges = np.quantile(rows[:, 0], [0, 1 / 3, 2 / 3, 1]) if len(rows) else np.zeros(4)
    by_size = []
    for low, high in zip(edges[:-1], edges[1:]):
        part = rows[(rows[:, 0] >= low) & (rows[:, 0] <= high)]
        by_size.append({"size_px": [float(low), float(high)], "keypoints": len(part),
                        "distance_ratio": float(np.median(part[:, 2])),
                        "error": float(part[:, 3].mean())})
    by_keypoint = {}
    for slot, name in enumerate(schema.KEYPOINT_NAMES):
        part = rows[rows[:, 1] == slot]
        if len(part):
            by_keypoint[name] = {"keypoints": len(part),
                                 "distance_ratio": float(np.median(part[:, 2])),
                                 "error": float(part[:, 3].mean())}
    return {"by_size": by_size, "by_keypoint": by_keypoint,
            "distance_ratio": float(np.median(rows[:, 2])) if len(rows) else -1.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--conf", type=float, default=0.25)
    parser.add_argument("--imgsz", type=int)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "keypoint_layout.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = summary(matched_keypoints(args.weights, args.data, args.split, args.conf,
                                       args.imgsz))
    print("shoot size (px)  keypoints  predicted/true distance from centre  error/size")
    for entry in result["by_size"]:
        low, high = entry["size_px"]
        print(f"{low:6.1f}-{high:6.1f}  {entry['keypoints']:9d}  "
              f"{entry['distance_ratio']:35.3f}  {entry['error']:10.3f}")
    print("\nkeypoint        keypoints  predicted/true distance  error/size")
    for name, entry in result["by_keypoint"].items():
        print(f"{name:14s}  {entry['keypoints']:9d}  {entry['distance_ratio']:23.3f}  "
              f"{entry['error']:10.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"weights": str(args.weights), "split": args.split,
                                    "conf": args.conf, **result}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
