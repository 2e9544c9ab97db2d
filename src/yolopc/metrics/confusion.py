"""Grade confusion: which grade each shoot was detected as, whatever its true grade.

Class-agnostic matching at one confidence: per image, the detections with ``score >= conf`` go
in descending score order (stable, as pycocotools sorts) and each takes the unmatched ground
truth of any class with the highest IoU at or above ``iou`` (:mod:`yolopc.metrics.matching`).
A matched pair counts in the row of the ground truth's grade and the column of the
detection's; a ground truth left unmatched is ``missed``, a detection left unmatched a false
positive of its grade. ``double_graded`` counts the ground truths that overlap (IoU >= ``iou``)
at least one detection of every grade above the confidence: one shoot reported as both a Bud1
and a Bud2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.detections import Detections
from yolopc.metrics.matching import box_iou, match_greedy_many

MISSED = "missed"


def grade_confusion(
    images: Sequence[tuple[Shoots, Detections]], conf: float, iou: float = 0.5
) -> dict:
    """The grade confusion of a set of images (ground truth, detections) at confidence ``conf``.

    Returns ``{"conf": conf, "matrix": {true grade: {detected grade: n, ..., "missed": n}},
    "false_positives": {detected grade: n}, "double_graded": n}``, plain ints.
    """
    num = schema.NUM_CLASSES
    matrix = np.zeros((num, num + 1), np.int64)  # truth x (detected grade..., missed)
    false_positives = np.zeros(num, np.int64)
    double_graded = 0
    overlaps, det_classes = _overlaps(images, conf)
    threshold = np.array([iou])
    matched = match_greedy_many(overlaps, [np.zeros(s.shape[1], bool) for s in overlaps],
                                threshold)
    for (gt, _), overlap, classes, (matches, _) in zip(images, overlaps, det_classes, matched):
        match = matches[0]
        found = match >= 0
        np.add.at(matrix, (gt.classes[match[found]], classes[found]), 1)
        np.add.at(false_positives, classes[~found], 1)
        missed = np.ones(len(gt), bool)
        missed[match[found]] = False
        np.add.at(matrix, (gt.classes[missed], num), 1)
        close = overlap >= iou  # (D, G)
        graded = [(close & (classes == k)[:, None]).any(axis=0) for k in range(num)]
        double_graded += int(np.logical_and.reduce(graded).sum())
    names = schema.CLASS_NAMES
    return {
        "conf": float(conf),
        "matrix": {truth: {**{grade: int(matrix[t, d]) for d, grade in enumerate(names)},
                           MISSED: int(matrix[t, num])}
                   for t, truth in enumerate(names)},
        "false_positives": {grade: int(false_positives[d]) for d, grade in enumerate(names)},
        "double_graded": double_graded,
    }


def _overlaps(
    images: Sequence[tuple[Shoots, Detections]], conf: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per image: the IoU (D, G) of the detections at or above ``conf`` (descending score,
    stable) with every ground truth, and those detections' classes (D,)."""
    overlaps, classes = [], []
    for gt, pred in images:
        keep = np.flatnonzero(pred.scores >= conf)
        keep = keep[np.argsort(-pred.scores[keep], kind="mergesort")]
        overlaps.append(box_iou(pred.boxes[keep], gt.boxes))
        classes.append(pred.classes[keep])
    return overlaps, classes
