"""Small scenes whose metrics are worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.metrics import Detections, Evaluator, compute_metrics, format_metrics

OWNED = np.asarray(schema.CLASS_KEYPOINT_MASK)


def shoot(cls: int, x: float, y: float, w: float = 40, h: float = 100) -> tuple:
    """One shoot with every owned keypoint labelled (picking point and bud top hidden)."""
    kpts = np.zeros((6, 3))
    fractions = [(0.5, 0.1), (0.8, 0.3), (0.2, 0.4), (0.5, 0.5), (0.5, 0.7), (0.5, 0.9)]
    for slot, (fx, fy) in enumerate(fractions):
        if OWNED[cls, slot]:
            kpts[slot] = (x + fx * w, y + fy * h, 1 if slot in (0, 5) else 2)
    return cls, [x, y, x + w, y + h], kpts


def scene(*shoots: tuple, occlusion: list[float | None] | None = None) -> Shoots:
    classes, boxes, kpts = zip(*shoots) if shoots else ((), (), ())
    return Shoots.stack(list(classes), list(boxes), list(kpts),
                        occlusion or [None] * len(shoots))


def detections(gt: Shoots, scores: list[float] | None = None) -> Detections:
    """Perfect detections of ``gt``: its boxes and keypoints, keypoint confidence 0.9."""
    kpts = gt.keypoints.copy()
    kpts[..., 2] = 0.9
    scores = np.linspace(0.9, 0.5, len(gt)) if scores is None else np.asarray(scores, float)
    return Detections(gt.classes.copy(), scores, gt.boxes.copy(), kpts)


def join(a: Detections, b: Detections) -> Detections:
    return Detections(*(np.concatenate([getattr(a, k), getattr(b, k)])
                         for k in ("classes", "scores", "boxes", "keypoints")))


def test_perfect_predictions_score_one_everywhere():
    gts = [scene(shoot(0, 10, 10), shoot(1, 100, 20)), scene(shoot(1, 50, 50), shoot(1, 200, 50))]
    metrics = compute_metrics(gts, [detections(gt) for gt in gts])
    for scope in [metrics, *metrics["per_class"].values()]:
        for key in ("box_P", "box_R", "box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95"):
            assert scope[key] == pytest.approx(1.0), key
        assert scope["APK"] == pytest.approx(100.0)
        assert scope["NME"] == 0.0
        assert set(scope["nme_per_keypoint"].values()) == {0.0}
    assert metrics["images"] == 2
    assert metrics["instances"] == 4
    assert metrics["per_class"]["Bud1"]["instances"] == 1


def test_one_shifted_keypoint_gives_the_hand_worked_oks_and_nme():
    gt = scene(shoot(1, 0, 0, w=40, h=100))
    pred = detections(gt)
    pred.keypoints[0, 5, :2] += (6, 8)  # the picking point, 10 px off; box area 4000
    metrics = compute_metrics([gt], [pred])
    oks = (5 + np.exp(-100 / (2 * 0.05) ** 2 / 4000 / 2)) / 6  # 0.8811
    assert metrics["APK"] == pytest.approx(100 * oks)
    assert metrics["NME"] == pytest.approx(10 / np.sqrt(4000) / 6)
    assert metrics["nme_per_keypoint"]["picking_point"] == pytest.approx(10 / np.sqrt(4000))
    assert metrics["nme_per_keypoint"]["bud_top"] == 0.0
    assert metrics["pose_AP50"] == pytest.approx(1.0)
    assert metrics["pose_AP50_95"] == pytest.approx(0.8)  # OKS 0.881 passes 0.50 ... 0.85
    assert metrics["box_AP50_95"] == pytest.approx(1.0)


def test_bud1_leaf2_slots_never_affect_anything():
    unlabelled = shoot(0, 300, 10)
    unlabelled[2][:] = 0.0  # no labelled keypoint: OKS measures to the grown box
    gt = scene(shoot(0, 10, 10), shoot(0, 100, 10), unlabelled)
    pred = detections(gt)
    pred.keypoints[:, :, :2] += 3.0
    results = []
    for garbage in (0.0, 1e4):
        moved = Detections(pred.classes, pred.scores, pred.boxes, pred.keypoints.copy())
        moved.keypoints[:, [2, 4], :2] = garbage
        results.append(compute_metrics([gt], [moved]))
    assert results[0] == results[1]
    assert results[0]["nme_per_keypoint"]["leaf2_top"] == -1.0
    assert set(results[0]["per_class"]["Bud1"]["nme_per_keypoint"]) == set(
        schema.CLASS_KEYPOINTS["Bud1"])


def test_wrong_class_detection_is_a_false_positive_for_its_class():
    gt = scene(shoot(0, 10, 10), shoot(1, 100, 10))
    wrong = detections(scene(shoot(1, 10, 10)), scores=[0.95])
    metrics = compute_metrics([gt], [join(detections(gt, [0.9, 0.8]), wrong)])
    assert metrics["per_class"]["Bud1"]["box_AP50"] == pytest.approx(1.0)
    assert metrics["per_class"]["Bud2"]["box_AP50"] == pytest.approx(0.5)  # FP ranked first
    assert metrics["per_class"]["Bud2"]["pose_AP50"] == pytest.approx(0.5)
    assert metrics["box_AP50"] == pytest.approx(0.75)


def test_hidden_keypoints_count_like_visible_ones():
    values = []
    for visibility in (schema.OCCLUDED, schema.VISIBLE):
        gt = scene(shoot(1, 0, 0))
        gt.keypoints[0, 0, 2] = visibility
        pred = detections(gt)
        pred.keypoints[0, 0, :2] += 5.0
        values.append(compute_metrics([gt], [pred])["NME"])
    assert values[0] == values[1] > 0


def test_ground_truth_without_labelled_keypoints_is_ignored_for_pose_only():
    gt = scene(shoot(1, 10, 10), shoot(1, 100, 10))
    gt.keypoints[1] = 0.0
    pred = detections(gt, scores=[0.5, 0.9])
    pred.keypoints[1] = detections(scene(shoot(1, 100, 10))).keypoints[0]  # inside its box
    both = compute_metrics([gt], [pred])
    assert both["pose_AP50"] == pytest.approx(1.0)  # the first detection is not a false positive
    assert both["APK"] == pytest.approx(100.0)
    assert both["instances"] == 2
    first_only = compute_metrics([gt], [detections(gt.select(np.array([0])))])
    assert first_only["pose_AP50"] == pytest.approx(1.0)  # nor is the shoot missed
    assert first_only["box_AP50"] == pytest.approx(51 / 101)  # recall 0.5: 51 of 101 points


def test_only_the_best_300_detections_per_image_and_class_count():
    gt = scene(shoot(0, 0, 0, w=10, h=10))
    far = [shoot(0, 20 + 12 * (i % 40), 20 + 12 * (i // 40), w=10, h=10) for i in range(300)]
    for false_positives, expected_zero in ((299, False), (300, True)):
        pred = join(detections(scene(*far[:false_positives]), [0.9] * false_positives),
                    detections(gt, [0.1]))
        metrics = compute_metrics([gt], [pred])
        assert (metrics["box_AP50"] == 0.0) is expected_zero


def test_precision_and_recall_at_the_best_mean_f1():
    gt = scene(shoot(0, 0, 0), shoot(0, 100, 0))
    pred = join(detections(gt, [0.9, 0.3]), detections(scene(shoot(0, 300, 0)), [0.8]))
    metrics = compute_metrics([gt], [pred])
    # F1 is 0.8 for every confidence up to 0.3 (P 2/3, R 1), lower above
    assert metrics["box_P"] == pytest.approx(2 / 3)
    assert metrics["box_R"] == pytest.approx(1.0)
    assert metrics["box_F1"] == pytest.approx(0.8)
    assert metrics["box_conf"] <= 0.3


def test_nothing_to_judge_is_minus_one():
    metrics = Evaluator().compute()
    assert metrics["images"] == 0
    assert metrics["box_AP50"] == metrics["APK"] == metrics["NME"] == -1.0
    only_bud2 = compute_metrics([scene(shoot(1, 0, 0))], [Detections()])
    assert only_bud2["per_class"]["Bud1"]["box_AP50"] == -1.0
    assert only_bud2["box_AP50"] == 0.0  # the mean skips the class without ground truth


def test_shoots_without_occlusion_are_of_unknown_occlusion():
    gt = scene(shoot(0, 10, 10))
    bare = Shoots(gt.classes, gt.boxes, gt.keypoints)
    assert list(compute_metrics([bare], [detections(gt)])["occlusion"]) == ["unknown"]


def test_metrics_are_json_and_print_as_tables():
    gts = [scene(shoot(0, 10, 10), shoot(1, 100, 20), occlusion=[0.0, 0.2])]
    metrics = compute_metrics(gts, [detections(gts[0])], lighting=["normal"])
    assert json.loads(json.dumps(metrics, allow_nan=False)) == metrics
    text = format_metrics(metrics)
    for word in ("Bud1", "Bud2", "By lighting", "normal", "By occlusion", "light", "APK"):
        assert word in text


def test_bad_input_is_refused_with_the_image_named():
    evaluator = Evaluator()
    gt = scene(shoot(0, 0, 0))
    bad = Detections(np.array([0]), np.array([0.5]), np.zeros((1, 4)), np.zeros((1, 4, 3)))
    with pytest.raises(ValueError, match=r"image 'a': predictions need .* keypoints \(M, 6, 3\)"):
        evaluator.update(gt, bad, image_id="a")
    evaluator.update(gt, Detections(), image_id="b")
    with pytest.raises(ValueError, match="image 'b' was added twice"):
        evaluator.update(gt, Detections(), image_id="b")
    with pytest.raises(ValueError, match="all ints or all strings"):
        evaluator.update(gt, Detections(), image_id=3)
    with pytest.raises(ValueError, match="lighting must be one of"):
        evaluator.update(gt, Detections(), image_id="c", lighting="dim")
    with pytest.raises(ValueError, match="class id 2"):
        evaluator.update(scene((2, [0, 0, 1, 1], np.zeros((6, 3)))), Detections(), "d")
    with pytest.raises(ValueError, match="6 positive numbers"):
        Evaluator(sigmas=[0.05] * 4)
