"""Keypoint layout: does the model follow each shoot's shape (spread ratio 1, R^2 1), or
predict one mean layout for all (ratio 0, R^2 0)?"""

from __future__ import annotations

import numpy as np
import pytest
from test_metric_cases import scene

from yolopc import schema
from yolopc.metrics import Detections, compute_metrics
from yolopc.metrics.keypoints import layout_summary, relative_layout

OWNED = np.asarray(schema.CLASS_KEYPOINT_MASK)


def varied_shoots(count: int = 12, seed: int = 0):
    """Shoots of both classes, each with its own keypoint layout inside a 40 x 100 box."""
    rng = np.random.default_rng(seed)
    shoots = []
    for i in range(count):
        cls, x, y = i % 2, 60.0 * i, 10.0
        kpts = np.zeros((6, 3))
        fractions = rng.uniform(0.1, 0.9, (6, 2))
        kpts[OWNED[cls], :2] = (x, y) + fractions[OWNED[cls]] * (40, 100)
        kpts[OWNED[cls], 2] = 2
        shoots.append((cls, [x, y, x + 40, y + 100], kpts))
    return scene(*shoots)


def predicted_in_boxes(gt, boxes: np.ndarray, layout: np.ndarray) -> Detections:
    """Detections of ``gt``'s classes at ``boxes`` (N, 4) with keypoints placed at ``layout``
    (N, 6, 2), relative to each box in box units."""
    centre = (boxes[:, None, :2] + boxes[:, None, 2:]) / 2
    size = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    kpts = np.concatenate([centre + layout * size[:, None, None],
                           np.full((len(boxes), 6, 1), 0.9)], axis=-1)
    return Detections(gt.classes.copy(), np.linspace(0.9, 0.5, len(gt)), boxes, kpts)


def moved_boxes(gt) -> np.ndarray:
    """Each box shifted by (5, 3) px and grown 1.2 times about its centre (IoU 0.6 or so)."""
    centre = (gt.boxes[:, :2] + gt.boxes[:, 2:]) / 2 + (5, 3)
    half = (gt.boxes[:, 2:] - gt.boxes[:, :2]) / 2 * 1.2
    return np.concatenate([centre - half, centre + half], axis=1)


def true_layout(gt) -> np.ndarray:
    return relative_layout(gt.keypoints[..., :2], gt.boxes)


def test_the_true_layout_in_other_boxes_gives_ratio_one_and_r2_one():
    gt = varied_shoots()
    pred = predicted_in_boxes(gt, moved_boxes(gt), true_layout(gt))
    metrics = compute_metrics([gt], [pred])
    assert metrics["box_AP50"] == pytest.approx(1.0)  # every shoot is matched
    for scope in (metrics, *metrics["per_class"].values()):
        assert scope["kpt_spread_ratio"] == pytest.approx(1.0)
        assert scope["kpt_layout_r2"] == pytest.approx(1.0)
    assert metrics["per_class"]["Bud1"]["kpt_spread_per_keypoint"] == pytest.approx(
        {"bud_top": 1.0, "leaf1_top": 1.0, "leaf1_base": 1.0, "picking_point": 1.0})


def test_one_mean_layout_for_every_shoot_gives_ratio_zero_and_r2_zero():
    gt = varied_shoots()
    layout = true_layout(gt)
    mean = np.zeros_like(layout)
    for cls in (0, 1):
        mean[gt.classes == cls] = layout[gt.classes == cls].mean(axis=0)
    metrics = compute_metrics([gt], [predicted_in_boxes(gt, moved_boxes(gt), mean)])
    for name in schema.CLASS_NAMES:
        scope = metrics["per_class"][name]
        assert scope["kpt_spread_ratio"] == pytest.approx(0.0, abs=1e-9)
        assert scope["kpt_layout_r2"] == pytest.approx(0.0, abs=1e-9)
        assert max(scope["kpt_spread_per_keypoint"].values()) == pytest.approx(0.0, abs=1e-9)


def test_a_fixed_layout_away_from_the_mean_is_worse_than_the_mean():
    gt = varied_shoots()
    fixed = np.zeros((len(gt), 6, 2))  # every keypoint at its box's centre
    metrics = compute_metrics([gt], [predicted_in_boxes(gt, gt.boxes.copy(), fixed)])
    assert metrics["kpt_spread_ratio"] == pytest.approx(0.0)
    assert metrics["kpt_layout_r2"] < 0.0
    assert metrics["per_class"]["Bud2"]["kpt_layout_r2"] < 0.0


def test_layout_summary_by_hand():
    # one slot (bud_top) in two shoots: true x 0 and 0.2 (spread 0.1), predicted 0 and 0.3
    # (spread 0.15): ratio 1.5; R^2 = 1 - (0 + 0.1^2) / (0.1^2 + 0.1^2) = 0.5
    true = np.full((2, 6, 2), np.nan)
    pred = np.full((2, 6, 2), np.nan)
    true[:, 0] = [[0.0, 0.0], [0.2, 0.0]]
    pred[:, 0] = [[0.0, 0.0], [0.3, 0.0]]
    true[0, 5], pred[0, 5] = (0.0, 0.4), (0.1, 0.4)  # a slot seen once: undefined, left out
    summary = layout_summary(true, pred, (0, 5))
    assert summary["kpt_spread_per_keypoint"] == pytest.approx(
        {"bud_top": 1.5, "picking_point": -1.0})
    assert summary["kpt_spread_ratio"] == pytest.approx(1.5)
    assert summary["kpt_layout_r2"] == pytest.approx(0.5)


def test_layout_without_two_shoots_is_undefined():
    gt = varied_shoots(count=1)
    metrics = compute_metrics([gt], [predicted_in_boxes(gt, gt.boxes.copy(), true_layout(gt))])
    assert metrics["kpt_spread_ratio"] == -1.0
    assert metrics["kpt_layout_r2"] == -1.0
    assert set(metrics["kpt_spread_per_keypoint"].values()) == {-1.0}


def test_relative_layout_is_in_units_of_the_box_size():
    boxes = np.array([[0.0, 0.0, 40.0, 90.0]])  # centre (20, 45), sqrt(w h) = 60
    xy = np.zeros((1, 6, 2))
    xy[0, 0] = (50.0, 15.0)
    assert relative_layout(xy, boxes)[0, 0] == pytest.approx([0.5, -0.5])
