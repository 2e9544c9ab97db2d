"""Box and pose AP, precision and recall, APK and NME of a set of images.

The pipeline, for every image and class:

1. :func:`prepare_image` sorts the class's detections by descending score (stable, as
   pycocotools' mergesort), keeps the first ``max_detections`` and computes their IoU and OKS
   with the class's ground truths (:class:`ClassCandidates`);
2. :func:`evaluate_images` matches them under an ignore rule (:mod:`yolopc.metrics.matching`,
   all images at once) and pairs each ground truth with the detection that matches it at IoU
   0.5 (:class:`ClassOutcome`);
3. :func:`summarise` pools the outcomes of many images per class: 101-point interpolated AP at
   0.50:0.05:0.95 as pycocotools' ``accumulate``, precision and recall at the best mean F1,
   APK and NME, the picking point's error in pixels (and in millimetres where the image has
   a depth map) and how well the keypoint layout follows each shoot
   (:mod:`yolopc.metrics.keypoints`).

A value with nothing to judge (a class without ground truth, a bucket without matches) is -1, as
pycocotools reports it; means over classes skip those.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.detections import Detections
from yolopc.metrics.keypoints import (
    distance_summary,
    keypoint_similarity,
    keypoint_summary,
    labelled_slots,
    layout_summary,
    normalised_errors,
    picking_point_distances,
    relative_layout,
)
from yolopc.metrics.matching import IOU_THRESHOLDS, box_iou, match_greedy_many

RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
"""pycocotools' 101 recall points of the interpolated precision."""
CONFIDENCE_GRID = np.linspace(0.0, 1.0, 1000)
"""Confidences at which precision, recall and F1 are read (as Ultralytics' ``ap_per_class``)."""
MAX_DETECTIONS = 300
"""Detections kept per image and class, highest scores first (docs/design.md section 4)."""
OWNED = np.asarray(schema.CLASS_KEYPOINT_MASK, bool)
"""(classes, 6) the keypoint slots each class owns."""


Predictions = Detections
"""The former name of :class:`~yolopc.detections.Detections` (the same class)."""


@dataclass
class ClassCandidates:
    """The detections (sorted, at most ``max_detections``) and ground truths of one class."""

    det_index: np.ndarray  # (D,) into the image's predictions, descending score
    gt_index: np.ndarray  # (G,) into the image's ground truth
    scores: np.ndarray  # (D,)
    iou: np.ndarray  # (D, G)
    oks: np.ndarray  # (D, G)
    labelled: np.ndarray  # (G,) number of labelled keypoints of each ground truth
    gt_mm: np.ndarray | None = None  # (G, 3) picking points in mm (NaN: no depth); None: no map
    det_mm: np.ndarray | None = None  # (D, 3) the same for the detections


@dataclass
class ClassOutcome:
    """The matching of one class in one image under one ignore rule; T thresholds, D detections."""

    scores: np.ndarray  # (D,)
    box_matched: np.ndarray  # (T, D) bool
    box_ignored: np.ndarray  # (T, D) bool
    pose_matched: np.ndarray  # (T, D) bool
    pose_ignored: np.ndarray  # (T, D) bool
    box_instances: int  # regular ground truths for box AP
    pose_instances: int  # regular ground truths for pose AP (box ones with a labelled keypoint)
    oks: np.ndarray  # (P,) OKS of each ground truth matched at IoU 0.5 with its detection
    errors: np.ndarray  # (P, 6) their normalised keypoint errors, NaN where not labelled
    picking_px: np.ndarray  # (P,) picking point error in pixels, NaN where not labelled
    picking_mm: np.ndarray  # (P,) 3D picking point error in mm, NaN where not measured
    no_depth: int  # pairs of images with a depth map left out of picking_mm: no valid depth
    layout_true: np.ndarray  # (P, 6, 2) relative_layout of the ground truths, NaN: not labelled
    layout_pred: np.ndarray  # (P, 6, 2) of their detections, each in its own box, NaN likewise

    @classmethod
    def concatenate(cls, outcomes: list[ClassOutcome]) -> ClassOutcome:
        """The outcomes of many images (or classes) as one, detections in the given order."""
        flags = np.zeros((len(IOU_THRESHOLDS), 0), bool)
        return cls(
            scores=np.concatenate([np.zeros(0)] + [o.scores for o in outcomes]),
            box_matched=np.concatenate([flags] + [o.box_matched for o in outcomes], axis=1),
            box_ignored=np.concatenate([flags] + [o.box_ignored for o in outcomes], axis=1),
            pose_matched=np.concatenate([flags] + [o.pose_matched for o in outcomes], axis=1),
            pose_ignored=np.concatenate([flags] + [o.pose_ignored for o in outcomes], axis=1),
            box_instances=sum(o.box_instances for o in outcomes),
            pose_instances=sum(o.pose_instances for o in outcomes),
            oks=np.concatenate([np.zeros(0)] + [o.oks for o in outcomes]),
            errors=np.concatenate(
                [np.zeros((0, schema.NUM_KEYPOINTS))] + [o.errors for o in outcomes]
            ),
            picking_px=np.concatenate([np.zeros(0)] + [o.picking_px for o in outcomes]),
            picking_mm=np.concatenate([np.zeros(0)] + [o.picking_mm for o in outcomes]),
            no_depth=sum(o.no_depth for o in outcomes),
            layout_true=np.concatenate([_NO_LAYOUT] + [o.layout_true for o in outcomes]),
            layout_pred=np.concatenate([_NO_LAYOUT] + [o.layout_pred for o in outcomes]),
        )


_NO_LAYOUT = np.zeros((0, schema.NUM_KEYPOINTS, 2))


def prepare_image(
    gt: Shoots,
    pred: Detections,
    sigmas: np.ndarray,
    max_detections: int = MAX_DETECTIONS,
    gt_mm: np.ndarray | None = None,
    pred_mm: np.ndarray | None = None,
) -> list[ClassCandidates]:
    """Per class: sorted, truncated detections and their IoU and OKS with the ground truths.

    ``gt_mm`` (N, 3) and ``pred_mm`` (M, 3): the picking points of the ground truths and of
    the detections in the camera frame, mm, NaN where there is no valid depth; None (both)
    when the image has no depth map.
    """
    candidates = []
    for class_id in range(schema.NUM_CLASSES):
        gt_index = np.flatnonzero(gt.classes == class_id)
        det_index = np.flatnonzero(pred.classes == class_id)
        order = np.argsort(-pred.scores[det_index], kind="mergesort")[:max_detections]
        det_index = det_index[order]
        gt_keypoints, gt_boxes = gt.keypoints[gt_index], gt.boxes[gt_index]
        candidates.append(
            ClassCandidates(
                det_index=det_index,
                gt_index=gt_index,
                scores=pred.scores[det_index],
                iou=box_iou(pred.boxes[det_index], gt_boxes),
                oks=keypoint_similarity(
                    pred.keypoints[det_index, :, :2], gt_keypoints, gt_boxes, OWNED[class_id],
                    sigmas,
                ),
                labelled=labelled_slots(gt_keypoints, OWNED[class_id]).sum(axis=1),
                gt_mm=None if gt_mm is None else gt_mm[gt_index],
                det_mm=None if pred_mm is None else pred_mm[det_index],
            )
        )
    return candidates


def evaluate_images(
    images: Sequence[tuple[Shoots, Detections, list[ClassCandidates]]],
    gt_in_bucket: Sequence[np.ndarray] | None = None,
) -> list[list[ClassOutcome]]:
    """Match every class of every image; per image, ``gt_in_bucket`` (N,) bool marks the regular
    ground truths (all of them when None).

    Ground truths outside the bucket are ignored; so are those without a labelled keypoint, for
    pose AP (as pycocotools ignores ``num_keypoints == 0``). A detection that matches nothing is
    a false positive in every bucket: there is no detection-side attribute to place it in one
    (pycocotools' area ranges can ignore it by its own area; occlusion cannot).
    """
    groups, box_ignore, pose_ignore = [], [], []
    for index, (gt, _, candidates) in enumerate(images):
        in_bucket = np.ones(len(gt), bool) if gt_in_bucket is None else gt_in_bucket[index]
        for class_id, c in enumerate(candidates):
            groups.append((index, class_id, c))
            box_ignore.append(~in_bucket[c.gt_index])
            pose_ignore.append(box_ignore[-1] | (c.labelled == 0))
    box = match_greedy_many([c.iou for _, _, c in groups], box_ignore)
    pose = match_greedy_many([c.oks for _, _, c in groups], pose_ignore)
    outcomes: list[list[ClassOutcome]] = [[] for _ in images]
    for g, (index, class_id, c) in enumerate(groups):
        gt, pred, _ = images[index]
        (box_matches, box_ignored), (pose_matches, pose_ignored) = box[g], pose[g]
        # APK and NME pair each regular ground truth with its detection at IoU 0.5.
        det = np.flatnonzero(box_matches[0] >= 0)
        match = box_matches[0][det]
        keep = ~box_ignore[g][match] & (c.labelled[match] > 0)
        det, match = det[keep], match[keep]
        rows, dets = c.gt_index[match], c.det_index[det]
        pred_xy, gt_keypoints = pred.keypoints[dets, :, :2], gt.keypoints[rows]
        picking_px = picking_point_distances(pred_xy, gt_keypoints, OWNED[class_id])
        picking_mm, no_depth = _picking_mm(c, det, match, ~np.isnan(picking_px))
        outcomes[index].append(
            ClassOutcome(
                scores=c.scores,
                box_matched=box_matches >= 0,
                box_ignored=box_ignored,
                pose_matched=pose_matches >= 0,
                pose_ignored=pose_ignored,
                box_instances=int((~box_ignore[g]).sum()),
                pose_instances=int((~pose_ignore[g]).sum()),
                oks=c.oks[det, match],
                errors=normalised_errors(pred_xy, gt_keypoints, gt.boxes[rows], OWNED[class_id]),
                picking_px=picking_px,
                picking_mm=picking_mm,
                no_depth=no_depth,
                **_layouts(pred_xy, pred.boxes[dets], gt_keypoints, gt.boxes[rows],
                           OWNED[class_id]),
            )
        )
    return outcomes


def _picking_mm(
    c: ClassCandidates, det: np.ndarray, match: np.ndarray, labelled: np.ndarray
) -> tuple[np.ndarray, int]:
    """(P,) 3D picking point error in mm of the pairs (``det``, ``match``) into ``c``, NaN
    where not measured, and how many pairs with a ``labelled`` (P,) picking point had no
    valid depth at either point (0 without a depth map)."""
    if c.gt_mm is None or c.det_mm is None:
        return np.full(len(det), np.nan), 0
    error = np.linalg.norm(c.det_mm[det] - c.gt_mm[match], axis=-1)
    error = np.where(labelled, error, np.nan)
    return error, int((labelled & np.isnan(error)).sum())


def _layouts(pred_xy: np.ndarray, pred_boxes: np.ndarray, gt_keypoints: np.ndarray,
             gt_boxes: np.ndarray, owned: np.ndarray) -> dict[str, np.ndarray]:
    """``layout_true`` and ``layout_pred`` (P, 6, 2) of matched pairs, NaN where the ground
    truth's slot is not labelled (see :func:`~yolopc.metrics.keypoints.relative_layout`)."""
    labelled = labelled_slots(gt_keypoints, owned)[..., None]
    return {
        "layout_true": np.where(labelled, relative_layout(gt_keypoints[..., :2], gt_boxes),
                                np.nan),
        "layout_pred": np.where(labelled, relative_layout(pred_xy, pred_boxes), np.nan),
    }


def average_precision(
    scores: np.ndarray, matched: np.ndarray, ignored: np.ndarray, instances: int
) -> np.ndarray | None:
    """Interpolated precision (T, 101) of one class, as pycocotools' ``accumulate``.

    ``scores``: (N,) of the class's detections over all images, concatenated in image order;
    ``matched`` and ``ignored``: (T, N) bool; ``instances``: regular ground truths. Detections
    are ranked by descending score (stable); the precision envelope is read at recall
    0:0.01:1 (the first rank reaching each recall; 0 beyond the highest recall). AP at one
    threshold is the mean of its row. None when the class has no regular ground truth.
    """
    if instances == 0:
        return None
    order = np.argsort(-scores, kind="mergesort")
    tp = np.cumsum(matched[:, order] & ~ignored[:, order], axis=1, dtype=np.float64)
    fp = np.cumsum(~matched[:, order] & ~ignored[:, order], axis=1, dtype=np.float64)
    recall = tp / instances
    precision = tp / (fp + tp + np.spacing(1))
    envelope = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    interpolated = np.zeros((len(matched), len(RECALL_THRESHOLDS)))
    for t in range(len(matched)):
        ranks = np.searchsorted(recall[t], RECALL_THRESHOLDS, side="left")
        reached = ranks < len(order)
        interpolated[t, reached] = envelope[t, ranks[reached]]
    return interpolated


def precision_recall_at_best_f1(
    scores: list[np.ndarray], true_positive: list[np.ndarray], instances: list[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Per-class precision, recall and F1 at the confidence that maximises the mean F1.

    One entry per class: ``scores`` (N_k,) and ``true_positive`` (N_k,) bool of its non-ignored
    detections at IoU 0.5, ``instances`` its regular ground truths. As Ultralytics'
    ``ap_per_class``: each class's precision and recall curves are interpolated on a grid of
    1000 confidences in [0, 1] (a class without detections scores 0), F1 is averaged over the
    classes with ground truth, and all classes are read at the one confidence where that mean
    is highest. Ultralytics smooths the mean F1 curve before taking its maximum; this takes
    the maximum itself. Classes without ground truth get -1. Returns (K,) precision, recall,
    F1 and the confidence.
    """
    num_classes = len(instances)
    present = np.asarray(instances) > 0
    p_curve = np.zeros((num_classes, len(CONFIDENCE_GRID)))
    r_curve = np.zeros((num_classes, len(CONFIDENCE_GRID)))
    for k in np.flatnonzero(present):
        if len(scores[k]) == 0:
            continue
        order = np.argsort(-scores[k], kind="mergesort")
        tpc = np.cumsum(true_positive[k][order])
        fpc = np.cumsum(~true_positive[k][order])
        ranked = -scores[k][order]
        r_curve[k] = np.interp(-CONFIDENCE_GRID, ranked, tpc / (instances[k] + 1e-16), left=0)
        p_curve[k] = np.interp(-CONFIDENCE_GRID, ranked, tpc / (tpc + fpc), left=1)
    f1_curve = 2 * p_curve * r_curve / (p_curve + r_curve + 1e-16)
    if not present.any():
        undefined = -np.ones(num_classes)
        return undefined, undefined, undefined, -1.0
    best = int(np.argmax(f1_curve[present].mean(axis=0)))
    pick = [np.where(present, curve[:, best], -1.0) for curve in (p_curve, r_curve, f1_curve)]
    return pick[0], pick[1], pick[2], float(CONFIDENCE_GRID[best])


def summarise(outcomes: list[list[ClassOutcome]]) -> dict:
    """Metrics of a set of images from their :func:`evaluate_images` outcomes (in image order).

    Returns the flat keys ``images``, ``instances``, ``box_P``, ``box_R``, ``box_F1``,
    ``box_conf``, ``box_AP50``, ``box_AP50_95``, ``pose_AP50``, ``pose_AP50_95``, ``APK``,
    ``NME``, ``nme_per_keypoint``, ``picking_point_px`` and ``picking_point_mm`` (see
    :func:`_picking_keys`), ``kpt_spread_ratio``, ``kpt_spread_per_keypoint`` and
    ``kpt_layout_r2`` (:func:`~yolopc.metrics.keypoints.layout_summary`), and ``per_class``
    (class name -> the same keys but ``images`` and ``box_conf``). Means over classes skip
    classes without ground truth (-1), as pycocotools' mAP does; the keypoint keys pool the
    matched ground truths of all classes.
    """
    pooled = [
        ClassOutcome.concatenate([image[k] for image in outcomes])
        for k in range(schema.NUM_CLASSES)
    ]
    counted = [~p.box_ignored[0] for p in pooled]
    precision, recall, f1, conf = precision_recall_at_best_f1(
        [p.scores[keep] for p, keep in zip(pooled, counted)],
        [p.box_matched[0][keep] for p, keep in zip(pooled, counted)],
        [p.box_instances for p in pooled],
    )
    per_class = {}
    for k, name in enumerate(schema.CLASS_NAMES):
        p = pooled[k]
        box = average_precision(p.scores, p.box_matched, p.box_ignored, p.box_instances)
        pose = average_precision(p.scores, p.pose_matched, p.pose_ignored, p.pose_instances)
        per_class[name] = {
            "instances": p.box_instances,
            "box_P": float(precision[k]),
            "box_R": float(recall[k]),
            "box_F1": float(f1[k]),
            **_ap_keys("box", box),
            **_ap_keys("pose", pose),
            **_keypoint_keys(p, tuple(np.flatnonzero(OWNED[k]).tolist())),
        }
    metrics: dict = {"images": len(outcomes), "instances": sum(p.box_instances for p in pooled)}
    for key in ("box_P", "box_R", "box_F1", "box_AP50", "box_AP50_95", "pose_AP50",
                "pose_AP50_95"):
        defined = [entry[key] for entry in per_class.values() if entry[key] > -1]
        metrics[key] = float(np.mean(defined)) if defined else -1.0
    metrics["box_conf"] = conf
    everything = ClassOutcome.concatenate(pooled)
    metrics.update(_keypoint_keys(everything, tuple(range(schema.NUM_KEYPOINTS))))
    metrics["per_class"] = per_class
    return metrics


def _keypoint_keys(outcome: ClassOutcome, slots: tuple[int, ...]) -> dict:
    """APK, NME, picking point and layout keys of pooled outcomes, per-slot keys for ``slots``."""
    return {
        **keypoint_summary(outcome.oks, outcome.errors, slots),
        **_picking_keys(outcome),
        **layout_summary(outcome.layout_true, outcome.layout_pred, slots),
    }


def _picking_keys(outcome: ClassOutcome) -> dict:
    """``picking_point_px``: median, p90, mean and count of the picking point's error in the
    original image's pixels over the matched pairs whose picking point is labelled;
    ``picking_point_mm``: the same for the 3D error in mm, over the pairs of images with a
    depth map where both points have a valid depth, plus ``no_depth``, the pairs of such images
    left out because one of them has none. Without any depth map: -1, count 0, no_depth 0."""
    return {
        "picking_point_px": distance_summary(outcome.picking_px),
        "picking_point_mm": {**distance_summary(outcome.picking_mm),
                             "no_depth": outcome.no_depth},
    }


def _ap_keys(task: str, precision: np.ndarray | None) -> dict[str, float]:
    """``{task}_AP50`` and ``{task}_AP50_95`` from an interpolated precision (T, 101)."""
    if precision is None:
        return {f"{task}_AP50": -1.0, f"{task}_AP50_95": -1.0}
    return {f"{task}_AP50": float(precision[0].mean()), f"{task}_AP50_95": float(precision.mean())}
