"""Box and pose AP agree with pycocotools' COCOeval on random scenes full of awkward cases."""

from __future__ import annotations

import contextlib
import copy
import io
import math

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from yolopc import schema
from yolopc.data.formats import Shoots, coco_annotations, coco_document, coco_image
from yolopc.metrics import Detections, coco_results, compute_metrics

WIDTH, HEIGHT = 640, 480
SIGMAS = (0.05, 0.06, 0.07, 0.05, 0.08, 0.04)
OWNED = np.asarray(schema.CLASS_KEYPOINT_MASK)


def _half_pixels(value: float) -> float:
    """Boxes on a 0.5 px grid: COCO's xywh, its 3-decimal rounding and ``w * h`` stay exact."""
    return round(value * 2) / 2


def random_gt(rng: np.random.Generator, count: int) -> Shoots:
    """``count`` shoots of both classes; hidden (v=1) and unlabelled keypoints, a few Bud2 with
    no labelled keypoint, some with one, an occasional exact duplicate."""
    classes, boxes, keypoints, occlusion = [], [], [], []
    for _ in range(count):
        if classes and rng.random() < 0.03:
            classes.append(classes[-1])
            boxes.append(list(boxes[-1]))
            keypoints.append(keypoints[-1].copy())
            occlusion.append(occlusion[-1])
            continue
        cls = int(rng.integers(0, 2))
        w, h = _half_pixels(rng.uniform(16, 80)), _half_pixels(rng.uniform(40, 160))
        x1, y1 = _half_pixels(rng.uniform(0, WIDTH - w)), _half_pixels(rng.uniform(0, HEIGHT - h))
        kpts = np.zeros((6, 3))
        for slot in np.flatnonzero(OWNED[cls]):
            if rng.random() < 0.85:
                kpts[slot] = (round(x1 + rng.uniform(0, w), 3), round(y1 + rng.uniform(0, h), 3),
                              rng.choice([1, 2], p=[0.3, 0.7]))
        roll = rng.random()
        if cls == 1 and roll < 0.06:
            kpts[:] = 0.0
        elif roll < 0.15:
            kpts[np.flatnonzero(kpts[:, 2] > 0)[1:]] = 0.0
        classes.append(cls)
        boxes.append([x1, y1, x1 + w, y1 + h])
        keypoints.append(kpts)
        occlusion.append(rng.choice([0.0, rng.uniform(0.01, 0.3), rng.uniform(0.31, 0.6), None]))
    return Shoots.stack(classes, boxes, keypoints, occlusion)


def random_predictions(rng: np.random.Generator, gt: Shoots, flood: int = 0) -> Detections:
    """Noisy detections of most shoots, some of the wrong class, duplicates, false positives
    (``flood`` more on class 0), tied scores (two decimals), garbage in unowned slots."""
    classes, scores, boxes, keypoints = [], [], [], []

    def add(cls: int, box: np.ndarray, kpts: np.ndarray, score: float) -> None:
        kpts = kpts.copy()
        kpts[~OWNED[cls], :2] = rng.uniform(-1000, 1000, (int((~OWNED[cls]).sum()), 2))
        kpts[:, 2] = rng.uniform(0, 1, 6)
        classes.append(cls)
        scores.append(round(score, 2))
        boxes.append(box)
        keypoints.append(kpts)

    for cls, box, kpts in zip(gt.classes, gt.boxes, gt.keypoints):
        if rng.random() > 0.85:
            continue
        size = np.array([box[2] - box[0], box[3] - box[1]])
        noise = rng.choice([0.01, 0.04, 0.1])
        shifted = box + rng.normal(0, noise, 4) * np.tile(size, 2)
        points = kpts.copy()
        points[:, :2] += rng.normal(0, rng.choice([0.02, 0.05, 0.15]), (6, 2)) * np.sqrt(
            size.prod())
        unlabelled = kpts[:, 2] == 0
        points[unlabelled, :2] = box[:2] + rng.uniform(0, 1, (int(unlabelled.sum()), 2)) * size
        predicted = int(cls) if rng.random() > 0.1 else 1 - int(cls)
        score = rng.uniform(0.05, 1)
        add(predicted, shifted, points, score)
        if rng.random() < 0.2:
            add(predicted, shifted + rng.normal(0, 2, 4), points, score * rng.uniform(0.5, 1))
    for index in range(int(rng.integers(0, 6)) + flood):
        x1, y1 = rng.uniform(0, WIDTH - 80), rng.uniform(0, HEIGHT - 160)
        box = np.array([x1, y1, x1 + rng.uniform(16, 80), y1 + rng.uniform(40, 160)])
        points = np.concatenate([rng.uniform(box[:2], box[2:], (6, 2)), np.zeros((6, 1))], 1)
        flooding = index < flood
        add(0 if flooding else int(rng.integers(0, 2)), box, points,
            rng.uniform(0, 0.3) if flooding else rng.uniform(0, 1))
    if not classes:
        return Detections()
    order = rng.permutation(len(classes))
    return Detections(np.asarray(classes)[order], np.asarray(scores)[order],
                       np.asarray(boxes)[order], np.asarray(keypoints)[order])


def random_scenes(seed: int, images: int = 20) -> tuple[list[Shoots], list[Detections]]:
    rng = np.random.default_rng(seed)
    gts = [random_gt(rng, int(rng.integers(0, 26))) for _ in range(images)]
    gts[1] = Shoots()  # an image with detections only
    preds = [random_predictions(rng, gt, flood=320 if i == 2 else 0) for i, gt in enumerate(gts)]
    preds[3] = Detections()  # an image with ground truth only
    return gts, preds


def coco_eval(gts, preds, iou_type, gt_area=None) -> np.ndarray:
    """pycocotools' interpolated precision (T, R, K) over area range 'all', 300 detections.

    ``gt_area``: optional (per image) replacement ``area`` of every ground truth, and then every
    detection's area is 1 and the range [0, 2]: a bucket in pycocotools' own ignore logic.
    """
    images = [coco_image(i + 1, f"{i}.jpg", WIDTH, HEIGHT, 100.0) for i in range(len(gts))]
    annotations = []
    for i, gt in enumerate(gts):
        annotations += coco_annotations(gt, i + 1, len(annotations) + 1)
    if gt_area is not None:
        areas = np.concatenate(gt_area)
        for ann, area in zip(annotations, areas):
            ann["area"] = float(area)
    ground_truth = COCO()
    ground_truth.dataset = coco_document(images, annotations, "agreement")
    with contextlib.redirect_stdout(io.StringIO()):
        ground_truth.createIndex()
        detections = ground_truth.loadRes(
            copy.deepcopy(coco_results({i + 1: p for i, p in enumerate(preds)}))
        )
        if gt_area is not None:
            for ann in detections.dataset["annotations"]:
                ann["area"] = 1.0
        evaluator = COCOeval(ground_truth, detections, iou_type)
        evaluator.params.maxDets = [300]
        evaluator.params.areaRng = [[0, 2] if gt_area is not None else [0, 1e10]]
        evaluator.params.areaRngLbl = ["all"]
        evaluator.params.kpt_oks_sigmas = np.asarray(SIGMAS)
        evaluator.evaluate()
        evaluator.accumulate()
    return evaluator.eval["precision"][:, :, :, 0, 0]


def expected_ap(precision: np.ndarray) -> dict[str, float]:
    """AP50 and AP50-95 overall and per class, as COCOeval.summarize averages them."""
    def mean(values: np.ndarray) -> float:
        values = values[values > -1]
        return float(values.mean()) if values.size else -1.0

    result = {"AP50": mean(precision[0]), "AP50_95": mean(precision)}
    for k, name in enumerate(schema.CLASS_NAMES):
        result[f"{name}/AP50"] = mean(precision[0, :, k])
        result[f"{name}/AP50_95"] = mean(precision[:, :, k])
    return result


def ours(metrics: dict, task: str) -> dict[str, float]:
    result = {"AP50": metrics[f"{task}_AP50"], "AP50_95": metrics[f"{task}_AP50_95"]}
    for name, entry in metrics["per_class"].items():
        result[f"{name}/AP50"] = entry[f"{task}_AP50"]
        result[f"{name}/AP50_95"] = entry[f"{task}_AP50_95"]
    return result


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_box_and_pose_ap_equal_pycocotools(seed):
    gts, preds = random_scenes(seed)
    metrics = compute_metrics(gts, preds, sigmas=SIGMAS, breakdowns=False)
    for task, iou_type in (("box", "bbox"), ("pose", "keypoints")):
        expected = expected_ap(coco_eval(gts, preds, iou_type))
        assert ours(metrics, task) == pytest.approx(expected, abs=1e-4), task
        assert 0.05 < expected["AP50_95"] < 0.95  # the scenes are neither trivial nor hopeless


@pytest.mark.parametrize("seed", [4, 5])
def test_occlusion_bucket_box_ap_equals_pycocotools_ignore_rule(seed):
    gts, preds = random_scenes(seed)
    metrics = compute_metrics(gts, preds, sigmas=SIGMAS)
    for level in ("none", "light", "moderate"):
        in_bucket = [
            np.asarray([schema.occlusion_level(None if math.isnan(o) else o) == level
                        for o in gt.occlusion], bool)
            for gt in gts
        ]
        gt_area = [np.where(inside, 1.0, 3.0) for inside in in_bucket]
        expected = expected_ap(coco_eval(gts, preds, "bbox", gt_area=gt_area))
        assert ours(metrics["occlusion"][level], "box") == pytest.approx(expected, abs=1e-4)
