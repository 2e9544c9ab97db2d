"""Lighting bins drop other images; occlusion levels ignore other ground truths (COCO's rule)."""

from __future__ import annotations

import numpy as np
import pytest
from test_metric_cases import detections, join, scene, shoot

from yolopc.data.formats import Shoots
from yolopc.metrics import compute_metrics


def _without(pred, index: int):
    keep = np.arange(len(pred)) != index
    return type(pred)(pred.classes[keep], pred.scores[keep], pred.boxes[keep],
                      pred.keypoints[keep])


def test_detection_on_a_ground_truth_of_another_level_is_neither_tp_nor_fp():
    gt = scene(shoot(0, 10, 10), shoot(0, 100, 10), occlusion=[0.0, 0.2])  # none, light
    stray = detections(scene(shoot(0, 300, 10)), [0.7])
    pred = join(detections(gt, [0.5, 0.9]), stray)  # the light one ranks first
    with_it = compute_metrics([gt], [pred])["occlusion"]["none"]
    without_it = compute_metrics([gt], [_without(pred, 1)])["occlusion"]["none"]
    for key in ("box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95", "APK", "NME"):
        assert with_it[key] == without_it[key], key
    assert with_it["box_AP50"] == pytest.approx(0.5)  # the stray detection is a false positive
    assert with_it["instances"] == 1


def test_a_detection_matching_nothing_is_a_false_positive_in_every_level():
    gt = scene(shoot(0, 10, 10), shoot(0, 100, 10), occlusion=[0.0, 0.5])
    pred = join(detections(gt, [0.5, 0.4]), detections(scene(shoot(0, 300, 10)), [0.9]))
    metrics = compute_metrics([gt], [pred])
    assert set(metrics["occlusion"]) == {"none", "moderate"}
    for level in metrics["occlusion"].values():
        assert level["box_AP50"] == pytest.approx(0.5)


def test_apk_of_a_level_pools_only_its_own_ground_truths():
    gt = scene(shoot(1, 10, 10), shoot(1, 100, 10), occlusion=[0.0, None])
    pred = detections(gt)
    pred.keypoints[1, :, :2] += 4.0
    metrics = compute_metrics([gt], [pred])
    assert metrics["occlusion"]["none"]["APK"] == pytest.approx(100.0)
    assert metrics["occlusion"]["unknown"]["APK"] < 100.0
    assert metrics["occlusion"]["unknown"]["per_class"]["Bud2"]["instances"] == 1
    assert metrics["occlusion"]["unknown"]["per_class"]["Bud1"]["instances"] == 0


def test_occlusion_levels_count_their_instances_per_class():
    gt = scene(shoot(0, 10, 10), shoot(1, 100, 10), shoot(1, 200, 10), shoot(0, 300, 10),
               occlusion=[0.0, 0.0, 0.3, 0.31])
    levels = compute_metrics([gt], [detections(gt)])["occlusion"]
    counts = {level: {name: entry["instances"] for name, entry in scope["per_class"].items()}
              for level, scope in levels.items()}
    assert counts == {"none": {"Bud1": 1, "Bud2": 1}, "light": {"Bud1": 0, "Bud2": 1},
                      "moderate": {"Bud1": 1, "Bud2": 0}}
    assert list(levels) == ["none", "light", "moderate"]


def test_a_lighting_bin_keeps_only_its_own_images():
    rng = np.random.default_rng(0)
    gts, preds, lighting = [], [], []
    for index in range(9):
        gt = scene(*[shoot(int(rng.integers(0, 2)), 60 * i, 10) for i in range(4)])
        pred = detections(gt, list(rng.uniform(0.2, 1, 4)))
        pred.boxes += rng.normal(0, 6, pred.boxes.shape)
        pred.keypoints[..., :2] += rng.normal(0, 3, pred.keypoints[..., :2].shape)
        gts.append(gt)
        preds.append(pred)
        lighting.append(["low", "high", None][index % 3])
    metrics = compute_metrics(gts, preds, lighting=lighting)
    assert list(metrics["lighting"]) == ["low", "high"]
    alone = compute_metrics(gts[::3], preds[::3], breakdowns=False)
    alone.pop("grade_confusion")  # overall metrics only
    assert metrics["lighting"]["low"] == alone
    assert metrics["lighting"]["low"]["images"] == 3
    assert metrics["images"] == 9


def test_an_image_without_ground_truth_still_brings_its_false_positives():
    fp = detections(scene(shoot(0, 300, 10)), [0.9])
    gt = scene(shoot(0, 10, 10))
    with_empty = compute_metrics([gt, Shoots()], [detections(gt, [0.5]), fp], ["low", "high"])
    assert with_empty["box_AP50"] == pytest.approx(0.5)
    assert with_empty["lighting"]["low"]["box_AP50"] == pytest.approx(1.0)
    assert with_empty["lighting"]["high"]["box_AP50"] == -1.0
