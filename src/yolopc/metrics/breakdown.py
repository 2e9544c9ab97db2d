"""Evaluation of a dataset: the :class:`Evaluator`, its lighting and occlusion breakdowns, tables.

The breakdowns follow docs/design.md section 4 (paper sections 3.4 and 3.5):

- lighting, per image: a bin keeps only its own images, as if the others were not there;
- occlusion, per ground truth: a level keeps every image, and ground truths of other levels are
  ignored with COCO's rule (a detection that matches one is neither a true nor a false
  positive). A detection that matches no ground truth at all is a false positive in every level,
  since nothing says which level it would belong to.

Only bins and levels that occur are reported, in the order of ``schema.LIGHTING_BINS`` and
``schema.OCCLUSION_LEVELS`` (then ``out_of_range``, ``heavy``, ``unknown``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.metrics.confusion import MISSED, grade_confusion
from yolopc.metrics.detection import (
    MAX_DETECTIONS,
    ClassCandidates,
    ClassOutcome,
    Detections,
    average_precision,
    evaluate_images,
    prepare_image,
    summarise,
)
from yolopc.metrics.keypoints import PICKING_POINT
from yolopc.pose.depth import back_project_points

LIGHTING_ORDER: tuple[str, ...] = tuple(name for name, _, _ in schema.LIGHTING_BINS) + (
    schema.LIGHTING_OUT_OF_RANGE,
)
OCCLUSION_ORDER: tuple[str, ...] = tuple(name for name, _, _ in schema.OCCLUSION_LEVELS) + (
    schema.OCCLUSION_HEAVY,
    schema.OCCLUSION_UNKNOWN,
)


@dataclass
class _Image:
    image_id: int | str
    lighting: str | None
    gt: Shoots
    pred: Detections
    occlusion: np.ndarray  # (N,) occlusion level name of each ground truth
    candidates: list[ClassCandidates]


class Evaluator:
    """Accumulates images, then computes every metric of docs/design.md section 4.

    ``sigmas``: the six per-slot OKS sigmas (``eval_oks_sigmas``). ``max_detections``: kept per
    image and class, highest scores first. ``breakdowns``: also compute the ``lighting`` and
    ``occlusion`` breakdowns (a few times the cost of the overall metrics).

    Usage: ``evaluator.update(shoots, predictions, image_id, lighting)`` for every image
    (with ``depth_mm=..., camera=...`` where it has a depth map), then
    ``metrics = evaluator.compute()`` and ``print(format_metrics(metrics))``.
    """

    def __init__(
        self,
        sigmas: Sequence[float] = schema.DEFAULT_EVAL_OKS_SIGMAS,
        max_detections: int = MAX_DETECTIONS,
        breakdowns: bool = True,
    ) -> None:
        self.sigmas = np.asarray(sigmas, np.float64)
        if self.sigmas.shape != (schema.NUM_KEYPOINTS,) or (self.sigmas <= 0).any():
            raise ValueError(f"sigmas must be {schema.NUM_KEYPOINTS} positive numbers, "
                             f"found {list(sigmas)}")
        self.max_detections = max_detections
        self.breakdowns = breakdowns
        self._images: list[_Image] = []
        self._ids: set[int | str] = set()

    def __len__(self) -> int:
        return len(self._images)

    def update(
        self,
        gt: Shoots,
        pred: Detections,
        image_id: int | str | None = None,
        lighting: str | None = None,
        depth_mm: np.ndarray | None = None,
        camera: Mapping[str, float] | None = None,
    ) -> None:
        """Add one image: its ground truth and its detections (shapes in :class:`Detections`).

        ``image_id`` defaults to the number of images added before; images are pooled in
        ascending id order (as pycocotools does), so ids must be all ints or all strings.
        ``lighting`` is the image's lighting bin (``schema.lighting_bin``), None when unknown:
        such an image counts overall but in no lighting bin. Each ground truth's occlusion level
        comes from ``gt.occlusion`` (``schema.occlusion_level``; NaN, or no occlusion array at
        all, is ``unknown``).

        ``depth_mm`` (H, W) in the camera's depth unit and ``camera`` (fx, fy, cx, cy, optionally
        width, height and depth_unit), both or neither: every true and predicted picking point is
        back-projected now for ``picking_point_mm`` (the truth and the prediction alike, by
        :func:`yolopc.pose.depth.back_project_points`: the nearest surface in a 15 x 15 window);
        the depth map itself is not kept.
        """
        image_id = len(self._images) if image_id is None else image_id
        if image_id in self._ids:
            raise ValueError(f"image {image_id!r} was added twice")
        if self._images and isinstance(image_id, str) != isinstance(
            self._images[0].image_id, str
        ):
            raise ValueError(f"image {image_id!r}: image ids must be all ints or all strings")
        if lighting is not None and lighting not in LIGHTING_ORDER:
            raise ValueError(f"image {image_id!r}: lighting must be one of {LIGHTING_ORDER} "
                             f"or None, found {lighting!r}")
        gt, pred = _checked_shoots(gt, image_id), _checked_predictions(pred, image_id)
        gt_mm, pred_mm = _picking_points_mm(gt, pred, depth_mm, camera, image_id)
        occlusion = np.asarray(
            [schema.occlusion_level(None if np.isnan(o) else float(o)) for o in gt.occlusion],
            dtype=object,
        )
        self._ids.add(image_id)
        self._images.append(
            _Image(image_id, lighting, gt, pred, occlusion,
                   prepare_image(gt, pred, self.sigmas, self.max_detections, gt_mm, pred_mm))
        )

    def precision_curves(self) -> dict[str, dict[str, list[float]]]:
        """Per class, the interpolated precision at IoU 0.5 (``box``) and OKS 0.5 (``pose``) at
        each of the 101 recalls 0, 0.01 .. 1 (``RECALL_THRESHOLDS``): pycocotools' PR curve,
        whose mean is AP50. A class without ground truth has no entry."""
        images = sorted(self._images, key=lambda image: image.image_id)
        outcomes = evaluate_images([(i.gt, i.pred, i.candidates) for i in images])
        curves = {}
        for k, name in enumerate(schema.CLASS_NAMES):
            pooled = ClassOutcome.concatenate([image[k] for image in outcomes])
            box = average_precision(pooled.scores, pooled.box_matched, pooled.box_ignored,
                                    pooled.box_instances)
            pose = average_precision(pooled.scores, pooled.pose_matched, pooled.pose_ignored,
                                     pooled.pose_instances)
            if box is not None:
                curves[name] = {"box": box[0].tolist(),
                                "pose": [] if pose is None else pose[0].tolist()}
        return curves

    def compute(self) -> dict:
        """The metrics of every image added (see :func:`yolopc.metrics.detection.summarise`).

        Adds ``grade_confusion`` at the best-F1 confidence ``box_conf``
        (:func:`yolopc.metrics.confusion.grade_confusion`), and ``lighting`` {bin: metrics} and
        ``occlusion`` {level: metrics}, each with its own ``per_class`` (but no grade
        confusion), when ``breakdowns`` is on. Every value is a plain int, float or dict.
        """
        images = sorted(self._images, key=lambda image: image.image_id)
        inputs = [(i.gt, i.pred, i.candidates) for i in images]
        outcomes = evaluate_images(inputs)
        metrics = summarise(outcomes)
        metrics["grade_confusion"] = grade_confusion([(i.gt, i.pred) for i in images],
                                                     metrics["box_conf"])
        if not self.breakdowns:
            return metrics
        metrics["lighting"] = {
            name: summarise([o for i, o in zip(images, outcomes) if i.lighting == name])
            for name in LIGHTING_ORDER
            if any(i.lighting == name for i in images)
        }
        metrics["occlusion"] = {
            level: summarise(evaluate_images(inputs, [i.occlusion == level for i in images]))
            for level in OCCLUSION_ORDER
            if any((i.occlusion == level).any() for i in images)
        }
        return metrics


def compute_metrics(
    ground_truth: Sequence[Shoots],
    predictions: Sequence[Detections],
    lighting: Sequence[str | None] | None = None,
    sigmas: Sequence[float] = schema.DEFAULT_EVAL_OKS_SIGMAS,
    max_detections: int = MAX_DETECTIONS,
    breakdowns: bool = True,
) -> dict:
    """One-shot :class:`Evaluator`: image ``i`` is ``ground_truth[i]`` with ``predictions[i]``."""
    if len(ground_truth) != len(predictions):
        raise ValueError(f"{len(ground_truth)} ground-truth images but "
                         f"{len(predictions)} prediction images")
    evaluator = Evaluator(sigmas, max_detections, breakdowns)
    for index, (gt, pred) in enumerate(zip(ground_truth, predictions)):
        evaluator.update(gt, pred, index, None if lighting is None else lighting[index])
    return evaluator.compute()


def _picking_points_mm(
    gt: Shoots,
    pred: Detections,
    depth_mm: np.ndarray | None,
    camera: Mapping[str, float] | None,
    image_id: int | str,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(N, 3) and (M, 3) picking points of the ground truths and detections in mm (camera
    frame, NaN where there is no valid depth), or (None, None) without a depth map."""
    if (depth_mm is None) != (camera is None):
        raise ValueError(f"image {image_id!r}: depth_mm and camera go together")
    if depth_mm is None:
        return None, None
    try:
        return (back_project_points(gt.keypoints[:, PICKING_POINT, :2], depth_mm, camera),
                back_project_points(pred.keypoints[:, PICKING_POINT, :2], depth_mm, camera))
    except ValueError as error:
        raise ValueError(f"image {image_id!r}: {error}") from None


def _checked_shoots(gt: Shoots, image_id: int | str) -> Shoots:
    n = len(gt.classes)
    occlusion = np.full(n, np.nan) if np.size(gt.occlusion) == 0 else gt.occlusion
    try:
        checked = Shoots(
            np.asarray(gt.classes, np.int64).reshape(n),
            np.asarray(gt.boxes, np.float64).reshape(n, 4),
            np.asarray(gt.keypoints, np.float64).reshape(n, schema.NUM_KEYPOINTS, 3),
            np.asarray(occlusion, np.float64).reshape(n),
        )
    except ValueError:
        raise ValueError(
            f"image {image_id!r}: ground truth needs classes (N,), boxes (N, 4), keypoints "
            f"(N, 6, 3) and occlusion (N,); found {np.shape(gt.classes)}, {np.shape(gt.boxes)}, "
            f"{np.shape(gt.keypoints)}, {np.shape(gt.occlusion)}"
        ) from None
    _check_classes(checked.classes, image_id, "ground truth")
    return checked


def _checked_predictions(pred: Detections, image_id: int | str) -> Detections:
    m = len(pred.classes)
    try:
        checked = Detections(
            np.asarray(pred.classes, np.int64).reshape(m),
            np.asarray(pred.scores, np.float64).reshape(m),
            np.asarray(pred.boxes, np.float64).reshape(m, 4),
            np.asarray(pred.keypoints, np.float64).reshape(m, schema.NUM_KEYPOINTS, 3),
        )
    except ValueError:
        raise ValueError(
            f"image {image_id!r}: predictions need classes (M,), scores (M,), boxes (M, 4) and "
            f"keypoints (M, 6, 3); found {np.shape(pred.classes)}, {np.shape(pred.scores)}, "
            f"{np.shape(pred.boxes)}, {np.shape(pred.keypoints)}"
        ) from None
    _check_classes(checked.classes, image_id, "predictions")
    return checked


def _check_classes(classes: np.ndarray, image_id: int | str, what: str) -> None:
    bad = classes[(classes < 0) | (classes >= schema.NUM_CLASSES)]
    if len(bad):
        raise ValueError(f"image {image_id!r}: {what} has class id {int(bad[0])}, "
                         f"not one of 0..{schema.NUM_CLASSES - 1}")


# --- tables ------------------------------------------------------------------------

_SUMMARY_COLUMNS = ("box_P", "box_R", "box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95",
                    "APK", "NME")
_OCCLUSION_COLUMNS = ("box_AP50", "pose_AP50", "APK", "NME")


def metrics_for_json(metrics: Any) -> Any:
    """A copy of ``metrics`` for ``metrics.json``: every -1 (nothing to judge, e.g. the NME of
    ``leaf2_top`` on a split without Bud2) and every non-finite number becomes ``None`` (JSON
    null), so a script that averages the values cannot take them for measurements."""
    if isinstance(metrics, dict):
        return {key: metrics_for_json(value) for key, value in metrics.items()}
    if isinstance(metrics, (list, tuple)):
        return [metrics_for_json(value) for value in metrics]
    if isinstance(metrics, float) and (metrics == -1.0 or not math.isfinite(metrics)):
        return None
    return metrics


def format_metrics(metrics: dict) -> str:
    """Readable tables: overall and per class, then by lighting, then by occlusion x class.

    Values of -1 (nothing to judge) print as ``-``. AP, P and R are fractions, APK a percentage,
    NME a fraction of the box size ``sqrt(w * h)``. The picking point's error is in pixels of
    the original image (and mm in 3D, shown when some image had a depth map); then the
    keypoint layout's spread ratio and R^2, and the grade confusion.
    """
    lines = [f"{metrics['images']} images, {metrics['instances']} instances; P and R at "
             f"confidence {_value(metrics['box_conf'])} (best mean F1 {_value(metrics['box_F1'])})"]
    rows = [["all", *_cells(metrics, ("instances", *_SUMMARY_COLUMNS))]]
    rows += [[name, *_cells(entry, ("instances", *_SUMMARY_COLUMNS))]
             for name, entry in metrics["per_class"].items()]
    lines += _table(["class", "instances", *_SUMMARY_COLUMNS], rows)
    lines.append("NME per keypoint: " + ", ".join(
        f"{name} {_value(value)}" for name, value in metrics["nme_per_keypoint"].items()
    ))
    lines += ["", "Picking point error (px: original image; mm: 3D) and keypoint layout "
                  "(spread: predicted / true; R^2 against the mean layout)"]
    lines += _picking_table(metrics)
    lines += ["", *_confusion_table(metrics["grade_confusion"])]
    if metrics.get("lighting"):
        columns = ("images", "instances", *_SUMMARY_COLUMNS[2:])
        lines += ["", "By lighting (mean grey level of each image)"]
        lines += _table(["lighting", *columns], [
            [name, *_cells(entry, columns)] for name, entry in metrics["lighting"].items()
        ])
    if metrics.get("occlusion"):
        columns = ("instances", *_OCCLUSION_COLUMNS)
        lines += ["", "By occlusion of each ground truth (pose_AP50 is the paper's mAP@0.5)"]
        lines += _table(["occlusion", "class", *columns], [
            [level, name, *_cells(scope, columns)]
            for level, entry in metrics["occlusion"].items()
            for name, scope in [("all", entry), *entry["per_class"].items()]
        ])
    return "\n".join(lines)


def _picking_table(metrics: dict) -> list[str]:
    """Picking point error, spread ratio and layout R^2: overall and per class."""
    with_mm = metrics["picking_point_mm"]["count"] > 0
    header = ["class", "px median", "px p90", "px n"]
    header += ["mm median", "mm p90", "mm n", "no depth"] if with_mm else []
    header += ["spread ratio", "layout R^2"]
    rows = []
    for name, entry in [("all", metrics), *metrics["per_class"].items()]:
        px, mm = entry["picking_point_px"], entry["picking_point_mm"]
        row = [name, _length(px["median"]), _length(px["p90"]), str(px["count"])]
        if with_mm:
            row += [_length(mm["median"]), _length(mm["p90"]), str(mm["count"]),
                    str(mm["no_depth"])]
        rows.append(row + [_value(entry["kpt_spread_ratio"]), _value(entry["kpt_layout_r2"])])
    return _table(header, rows)


def _confusion_table(confusion: dict) -> list[str]:
    """The grade-confusion matrix: true grades in rows, detected grades in columns."""
    grades = list(confusion["false_positives"])
    both = confusion["double_graded"]
    lines = [f"Grade confusion at confidence {_value(confusion['conf'])} (any grade matched at "
             f"IoU 0.5; rows: true grade); {both} shoot{'s' if both != 1 else ''} detected as "
             "both grades"]
    rows = [[truth, *(str(counts[g]) for g in grades), str(counts[MISSED])]
            for truth, counts in confusion["matrix"].items()]
    rows.append(["false positive", *(str(confusion["false_positives"][g]) for g in grades), ""])
    return lines + _table(["true \\ detected", *grades, MISSED], rows)


def _length(value: float) -> str:
    return "-" if value == -1 else f"{value:.1f}"


def _cells(entry: dict, keys: tuple[str, ...]) -> list[str]:
    return [str(entry[k]) if k in ("images", "instances") else _value(entry[k], k) for k in keys]


def _value(value: float, key: str = "") -> str:
    if value == -1:
        return "-"
    return f"{value:.1f}" if key == "APK" else f"{value:.3f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Columns padded to their widest cell: the first left-aligned, the others right-aligned."""
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    return [
        "  ".join(cell.ljust(w) if i == 0 else cell.rjust(w)
                  for i, (cell, w) in enumerate(zip(row, widths)))
        for row in [header, *rows]
    ]
