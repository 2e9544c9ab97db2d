"""Grade confusion: which grade each shoot was detected as, at the best-F1 confidence."""

from __future__ import annotations

import numpy as np
from test_metric_cases import detections, join, scene, shoot

from yolopc.metrics import Detections, compute_metrics, format_metrics
from yolopc.metrics.confusion import grade_confusion


def as_grade(pred: Detections, grade: int, scores: list[float]) -> Detections:
    """The same boxes and keypoints reported as ``grade`` with ``scores``."""
    return Detections(np.full(len(pred), grade), np.asarray(scores, float), pred.boxes.copy(),
                       pred.keypoints.copy())


def test_hand_worked_confusion_at_a_confidence():
    a, b, c = shoot(0, 10, 10), shoot(1, 100, 10), shoot(1, 200, 10)
    gt = scene(a, b, c)
    on_a, on_b, on_c = (detections(scene(s)) for s in (a, b, c))
    far = detections(scene(shoot(1, 400, 10)))
    pred = join(join(join(as_grade(on_a, 0, [0.9]), as_grade(on_a, 1, [0.8])),
                     join(as_grade(on_a, 1, [0.75]), as_grade(on_b, 0, [0.7]))),
                join(as_grade(far, 1, [0.6]), as_grade(on_c, 1, [0.1])))
    confusion = grade_confusion([(gt, pred)], conf=0.5)
    # a: Bud1 found as Bud1 (0.9), and twice more as Bud2: false positives, one double grade;
    # b: Bud2 found as Bud1; c: found only below the confidence, so missed
    assert confusion == {
        "conf": 0.5,
        "matrix": {"Bud1": {"Bud1": 1, "Bud2": 0, "missed": 0},
                   "Bud2": {"Bud1": 1, "Bud2": 0, "missed": 1}},
        "false_positives": {"Bud1": 0, "Bud2": 3},
        "double_graded": 1,
    }


def test_the_higher_score_takes_the_shoot_whatever_its_grade():
    gt = scene(shoot(1, 10, 10))
    on_it = detections(gt)
    pred = join(as_grade(on_it, 0, [0.9]), as_grade(on_it, 1, [0.6]))
    confusion = grade_confusion([(gt, pred)], conf=0.0)
    assert confusion["matrix"]["Bud2"] == {"Bud1": 1, "Bud2": 0, "missed": 0}
    assert confusion["false_positives"] == {"Bud1": 0, "Bud2": 1}
    assert confusion["double_graded"] == 1


def test_evaluator_reports_it_at_box_conf_overall_only():
    gts = [scene(shoot(0, 10, 10), shoot(1, 100, 10)), scene(shoot(1, 10, 10))]
    preds = [detections(gts[0], [0.9, 0.8]), as_grade(detections(gts[1]), 0, [0.95])]
    metrics = compute_metrics(gts, preds, lighting=["low", "high"])
    confusion = metrics["grade_confusion"]
    assert confusion["conf"] == metrics["box_conf"] <= 0.8  # the best mean F1 keeps them all
    assert confusion["matrix"] == {"Bud1": {"Bud1": 1, "Bud2": 0, "missed": 0},
                                   "Bud2": {"Bud1": 1, "Bud2": 1, "missed": 0}}
    assert "grade_confusion" not in metrics["lighting"]["low"]
    assert "grade_confusion" not in metrics["occlusion"]["unknown"]


def test_printed_confusion_table():
    gts = [scene(shoot(0, 10, 10), shoot(1, 100, 10)), scene(shoot(1, 10, 10))]
    preds = [detections(gts[0], [0.9, 0.8]), as_grade(detections(gts[1]), 0, [0.95])]
    lines = format_metrics(compute_metrics(gts, preds)).splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Grade confusion"))
    assert "0 shoots detected as both grades" in lines[start]
    assert lines[start + 1].split()[-3:] == ["Bud1", "Bud2", "missed"]
    assert lines[start + 2].split() == ["Bud1", "1", "0", "0"]
    assert lines[start + 3].split() == ["Bud2", "1", "1", "0"]
    assert lines[start + 4].split() == ["false", "positive", "0", "0"]
