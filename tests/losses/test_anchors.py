"""The anchor check: best possible recall, and re-fitting anchors to tall, narrow tea shoots."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from yolopc.data.formats import Shoots
from yolopc.losses.anchors import (
    best_possible_recall,
    check_anchors,
    check_anchors_on_boxes,
    dataset_box_wh,
    fit_anchors,
    ratio_metric,
)
from yolopc.models.yolo_pose import DEFAULT_ANCHORS

COCO_ANCHORS = torch.tensor(DEFAULT_ANCHORS).view(4, 3, 2)


def tea_boxes(n: int = 500, seed: int = 0) -> np.ndarray:
    """Small, tall, narrow shoots: w 3-30 px, h about 3 w, as in a 640 px tea photo."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(3, 30, n)
    return np.stack((w, 3 * w * rng.uniform(0.9, 1.1, n)), axis=1)


def test_ratio_metric_by_hand() -> None:
    # box 10 x 30 vs anchor 20 x 15: r = (0.5, 2), min(r, 1/r) = (0.5, 0.5) -> 0.5
    # box 10 x 30 vs anchor 10 x 30: 1
    fit = ratio_metric(np.array([[20.0, 15.0], [10.0, 30.0]]), np.array([[10.0, 30.0]]))
    assert fit == pytest.approx(np.array([[0.5, 1.0]]))


def test_anchors_equal_to_the_boxes_have_full_recall() -> None:
    boxes = tea_boxes(12)
    assert best_possible_recall(boxes, boxes) == 1.0


def test_recall_counts_boxes_beyond_anchor_t() -> None:
    anchors = np.array([[10.0, 10.0]])
    # 10x10 (ratio 1), 39x39 (3.9), 41x10 (4.1): two of three within 4
    boxes = np.array([[10.0, 10.0], [39.0, 39.0], [41.0, 10.0]])
    assert best_possible_recall(anchors, boxes, anchor_t=4.0) == pytest.approx(2 / 3)


def test_coco_anchors_miss_tea_shoots_and_refitted_anchors_cover_them() -> None:
    boxes = tea_boxes()
    assert best_possible_recall(COCO_ANCHORS, boxes) < 0.98

    anchors, report = check_anchors_on_boxes(COCO_ANCHORS, boxes, seed=0)
    assert anchors.shape == (4, 3, 2) and anchors.dtype == torch.float32
    assert report["refitted"] is True
    assert report["bpr_before"] < 0.98 <= report["bpr_after"]
    assert best_possible_recall(anchors, boxes) == pytest.approx(report["bpr_after"])
    areas = anchors.view(-1, 2).prod(dim=1)
    assert torch.all(areas[1:] >= areas[:-1])  # sorted small to large, finest level first
    assert "re-fitted" in report["message"]


def test_refit_is_deterministic_with_a_seed() -> None:
    boxes = tea_boxes()
    first, _ = check_anchors_on_boxes(COCO_ANCHORS, boxes, generations=100, seed=3)
    second, _ = check_anchors_on_boxes(COCO_ANCHORS, boxes, generations=100, seed=3)
    assert torch.equal(first, second)
    fitted = fit_anchors(boxes, n=12, generations=100, seed=3)
    assert np.array_equal(fit_anchors(boxes, n=12, generations=100, seed=3), fitted)


def test_anchors_that_fit_are_kept() -> None:
    boxes = tea_boxes()
    anchors, report = check_anchors_on_boxes(COCO_ANCHORS * 0.2, boxes)
    assert report["refitted"] is False and report["bpr_before"] >= 0.98
    assert torch.equal(anchors, COCO_ANCHORS * 0.2)
    assert report["bpr_after"] == report["bpr_before"]


def test_a_threshold_above_one_fits_anchors_that_would_have_been_kept() -> None:
    boxes = tea_boxes()
    anchors, report = check_anchors_on_boxes(COCO_ANCHORS * 0.2, boxes, bpr_threshold=1.01)
    assert report["refitted"] is True and report["bpr_after"] >= report["bpr_before"]
    assert not torch.equal(anchors, COCO_ANCHORS * 0.2)
    # the fitted anchors sit closer to the boxes: a better mean best-anchor ratio
    def fit(a: torch.Tensor) -> float:
        return float(ratio_metric(a.view(-1, 2).numpy(), boxes).max(axis=1).mean())

    assert fit(anchors) > fit(COCO_ANCHORS * 0.2)


def test_boxes_too_small_to_fit_keep_the_anchors() -> None:
    anchors, report = check_anchors_on_boxes(COCO_ANCHORS, np.full((5, 2), 1.0))
    assert report["bpr_before"] == 0.0 and not report["refitted"]
    assert torch.equal(anchors, COCO_ANCHORS) and "kept the old" in report["message"]


def test_fit_works_with_fewer_boxes_than_anchors() -> None:
    boxes = np.array([[8.0, 24.0], [12.0, 40.0], [20.0, 60.0]])
    anchors = fit_anchors(boxes, n=12, generations=50)
    assert anchors.shape == (12, 2) and np.isfinite(anchors).all()
    assert best_possible_recall(anchors, boxes) == 1.0


class ResizedShoots:
    """A dataset as :func:`dataset_box_wh` sees it: shoots already resized to ``imgsz``."""

    def __init__(self, shoots: list[Shoots], imgsz: int) -> None:
        self.shoots, self.imgsz = shoots, imgsz

    def __len__(self) -> int:
        return len(self.shoots)

    def load_resized(self, index: int) -> SimpleNamespace:
        return SimpleNamespace(shoots=self.shoots[index])


def test_dataset_box_wh_reads_the_resized_boxes() -> None:
    dataset = ResizedShoots([
        Shoots(classes=np.array([0]), boxes=np.array([[10.0, 20.0, 14.0, 32.0]])),
        Shoots(),
        Shoots(classes=np.array([1, 1]), boxes=np.array([[0.0, 0.0, 5.0, 9.0], [1, 1, 2, 4]])),
    ], imgsz=320)
    assert dataset_box_wh(dataset).tolist() == [[4.0, 12.0], [5.0, 9.0], [1.0, 3.0]]


def test_check_anchors_measures_the_dataset_at_the_training_size() -> None:
    wh = tea_boxes(200)
    boxes = np.concatenate((np.zeros_like(wh), wh), axis=1)  # xyxy from the origin
    dataset = ResizedShoots([Shoots(classes=np.zeros(len(boxes), int), boxes=boxes)], imgsz=640)
    anchors, report = check_anchors(COCO_ANCHORS, dataset, seed=1)
    assert report["refitted"] and report["bpr_after"] >= 0.98
    assert torch.equal(anchors, check_anchors_on_boxes(COCO_ANCHORS, wh, seed=1)[0])
    # Trained at 1280 px, the same shoots are twice as big
    _, report = check_anchors(COCO_ANCHORS, dataset, imgsz=1280, seed=1)
    assert report["bpr_before"] == best_possible_recall(COCO_ANCHORS, 2 * wh)
