"""Evaluation speed: yolopc.metrics beside pycocotools' COCOeval on the same synthetic scenes.

    python benchmarks/metrics_speed.py                    # 500 images x 20 shoots
    python benchmarks/metrics_speed.py --images 100 --shoots 40

Prints a table and writes ``docs/results/metrics.json``. pycocotools is timed for
``evaluate()`` + ``accumulate()`` with iouType ``bbox`` and then ``keypoints`` (300 detections,
area range all), its COCO objects built beforehand; yolopc for ``Evaluator.update`` over every
image + ``compute()``, which gives box and pose AP together plus P/R, APK and NME, once without
and once with the lighting and occlusion breakdowns. The table also shows how far the two
tools' AP numbers are apart.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import platform
import time
from importlib.metadata import version

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from helpers import RESULTS as RESULTS_DIR
from yolopc import schema
from yolopc.data.formats import Shoots, coco_annotations, coco_document, coco_image
from yolopc.metrics import Detections, Evaluator, coco_results

RESULTS = RESULTS_DIR / "metrics.json"
WIDTH, HEIGHT = 1280, 960
OWNED = np.asarray(schema.CLASS_KEYPOINT_MASK)


def random_boxes(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 4) tall xyxy boxes inside the image, like tea shoots."""
    size = np.stack([rng.uniform(30, 90, count), rng.uniform(80, 220, count)], 1)
    corner = rng.uniform(0, 1, (count, 2)) * ([WIDTH, HEIGHT] - size)
    return np.concatenate([corner, corner + size], 1).round(1)


def points_inside(rng: np.random.Generator, boxes: np.ndarray, third: np.ndarray) -> np.ndarray:
    """(N, 6, 3) keypoints spread over each box, with ``third`` (N, 6) as the third column."""
    xy = boxes[:, None, :2] + rng.uniform(0, 1, (len(boxes), 6, 2)) * (
        boxes[:, None, 2:] - boxes[:, None, :2])
    return np.concatenate([xy.round(2), third[..., None]], axis=-1)


def random_scene(rng: np.random.Generator, shoots: int) -> tuple[Shoots, Detections, str]:
    """``shoots`` labelled shoots, their noisy detections (a few missed, duplicated or of the
    wrong class) and a few false positives, and a lighting bin."""
    classes = rng.integers(0, schema.NUM_CLASSES, shoots)
    boxes = random_boxes(rng, shoots)
    visibility = np.where(rng.random((shoots, 6)) < 0.2, schema.OCCLUDED, schema.VISIBLE)
    keypoints = points_inside(rng, boxes, visibility)
    keypoints[~OWNED[classes]] = 0.0
    gt = Shoots(classes, boxes, keypoints, rng.choice([0.0, 0.15, 0.45], shoots))

    found = rng.random(shoots) < 0.9
    duplicate = found & (rng.random(shoots) < 0.1)
    index = np.concatenate([np.flatnonzero(found), np.flatnonzero(duplicate)])
    scale = np.sqrt((boxes[index, 2:] - boxes[index, :2]).prod(1))
    pred_boxes = boxes[index] + rng.normal(0, 0.05, (len(index), 4)) * scale[:, None]
    pred_kpts = keypoints[index].copy()
    pred_kpts[..., :2] += rng.normal(0, 0.05, (len(index), 6, 2)) * scale[:, None, None]
    pred_kpts[..., 2] = rng.uniform(0.3, 1, (len(index), 6))
    pred_classes = np.where(rng.random(len(index)) < 0.05, 1 - classes[index], classes[index])
    false_boxes = random_boxes(rng, int(rng.integers(0, 6)))
    pred = Detections(
        classes=np.concatenate([pred_classes, rng.integers(0, 2, len(false_boxes))]),
        scores=rng.uniform(0.05, 1, len(index) + len(false_boxes)),
        boxes=np.concatenate([pred_boxes, false_boxes]),
        keypoints=np.concatenate(
            [pred_kpts, points_inside(rng, false_boxes, np.ones((len(false_boxes), 6)))]),
    )
    lighting = str(rng.choice([name for name, _, _ in schema.LIGHTING_BINS]))
    return gt, pred, lighting


def time_yolopc(scenes, breakdowns: bool) -> tuple[float, dict]:
    start = time.perf_counter()
    evaluator = Evaluator(breakdowns=breakdowns)
    for image_id, (gt, pred, lighting) in enumerate(scenes, start=1):
        evaluator.update(gt, pred, image_id, lighting)
    metrics = evaluator.compute()
    return time.perf_counter() - start, metrics


def time_pycocotools(scenes, iou_type: str) -> tuple[float, np.ndarray]:
    """Seconds of evaluate() + accumulate(), and the precision array (T, R, K)."""
    images, annotations = [], []
    for image_id, (gt, _, _) in enumerate(scenes, start=1):
        images.append(coco_image(image_id, f"{image_id}.jpg", WIDTH, HEIGHT, 100.0))
        annotations += coco_annotations(gt, image_id, len(annotations) + 1)
    results = coco_results({i: pred for i, (_, pred, _) in enumerate(scenes, start=1)})
    with contextlib.redirect_stdout(io.StringIO()):
        ground_truth = COCO()
        ground_truth.dataset = coco_document(images, annotations, "benchmark")
        ground_truth.createIndex()
        evaluator = COCOeval(ground_truth, ground_truth.loadRes(copy.deepcopy(results)), iou_type)
        evaluator.params.maxDets = [300]
        evaluator.params.areaRng = [[0, 1e10]]
        evaluator.params.areaRngLbl = ["all"]
        evaluator.params.kpt_oks_sigmas = np.asarray(schema.DEFAULT_EVAL_OKS_SIGMAS)
        start = time.perf_counter()
        evaluator.evaluate()
        evaluator.accumulate()
        seconds = time.perf_counter() - start
    return seconds, evaluator.eval["precision"][:, :, :, 0, 0]


def largest_difference(metrics: dict, precision: dict[str, np.ndarray]) -> float:
    """The largest gap between yolopc's and pycocotools' AP50 / AP50-95, overall and per class."""
    gaps = []
    for task, p in precision.items():
        for k, name in enumerate(schema.CLASS_NAMES):
            entry = metrics["per_class"][name]
            gaps += [abs(entry[f"{task}_AP50"] - p[0, :, k].mean()),
                     abs(entry[f"{task}_AP50_95"] - p[:, :, k].mean())]
        gaps += [abs(metrics[f"{task}_AP50"] - p[0].mean()),
                 abs(metrics[f"{task}_AP50_95"] - p.mean())]
    return float(max(gaps))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=500)
    parser.add_argument("--shoots", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    scenes = [random_scene(rng, args.shoots) for _ in range(args.images)]

    runs = {}
    for name, measure in (
        ("pycocotools bbox", lambda: time_pycocotools(scenes, "bbox")),
        ("pycocotools keypoints", lambda: time_pycocotools(scenes, "keypoints")),
        ("yolopc box + pose", lambda: time_yolopc(scenes, breakdowns=False)),
        ("yolopc box + pose + breakdowns", lambda: time_yolopc(scenes, breakdowns=True)),
    ):
        timed = [measure() for _ in range(args.repeats)]
        runs[name] = (min(seconds for seconds, _ in timed), timed[0][1])
    pycocotools_s = runs["pycocotools bbox"][0] + runs["pycocotools keypoints"][0]
    gap = largest_difference(runs["yolopc box + pose"][1], {
        "box": runs["pycocotools bbox"][1], "pose": runs["pycocotools keypoints"][1]})

    detections = sum(len(pred) for _, pred, _ in scenes)
    print(f"{args.images} images, {args.images * args.shoots} shoots, {detections} detections; "
          f"best of {args.repeats}")
    print(f"{'evaluation':32s} {'seconds':>8s} {'speed-up':>9s}")
    print(f"{'pycocotools bbox + keypoints':32s} {pycocotools_s:8.3f} {'1.00x':>9s}")
    for name, (seconds, _) in runs.items():
        speedup = f"{pycocotools_s / seconds:.2f}x" if name.startswith("yolopc") else ""
        print(f"{'  ' + name if name.startswith('pyco') else name:32s} {seconds:8.3f} "
              f"{speedup:>9s}")
    metrics = runs["yolopc box + pose"][1]
    print(f"box AP50-95 {metrics['box_AP50_95']:.4f}, pose AP50-95 {metrics['pose_AP50_95']:.4f};"
          f" largest AP gap to pycocotools {gap:.1e}")

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "benchmark": "metrics",
        "peer": f"pycocotools {version('pycocotools')} COCOeval (evaluate + accumulate)",
        "data": f"synthetic {args.images} images x {args.shoots} shoots, {detections} detections",
        "repeats": args.repeats,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "seconds": {name: seconds for name, (seconds, _) in runs.items()},
        "speedup_vs_pycocotools": {
            name: pycocotools_s / seconds for name, (seconds, _) in runs.items()
            if name.startswith("yolopc")
        },
        "largest_ap_difference": gap,
        "box_AP50_95": metrics["box_AP50_95"],
        "pose_AP50_95": metrics["pose_AP50_95"],
    }, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
