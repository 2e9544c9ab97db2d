"""Evaluation of tea shoot detection and pose: COCO-style box and pose AP, P/R, APK, NME.

Our own COCO evaluation in numpy (it agrees with pycocotools), because the lighting and
occlusion breakdowns, APK and NME need the matching itself. Definitions: docs/design.md section 4.

    evaluator = Evaluator(sigmas=dataset.eval_oks_sigmas)
    for shoots, predictions, image_id, lighting in images:
        evaluator.update(shoots, predictions, image_id, lighting)  # + depth_mm=, camera=
    metrics = evaluator.compute()
    print(format_metrics(metrics))

- :mod:`~yolopc.metrics.keypoints`: OKS, normalised keypoint errors, APK and NME, the picking
  point's error, the keypoint layout's spread ratio and R^2
- :mod:`~yolopc.metrics.matching`: IoU and the greedy COCO matching with its ignore rule
- :mod:`~yolopc.metrics.detection`: AP, precision and recall of a set
- :mod:`~yolopc.metrics.confusion`: which grade each shoot was detected as
- :mod:`~yolopc.metrics.breakdown`: :class:`Evaluator`, lighting and occlusion, tables
- :mod:`~yolopc.metrics.coco_files`: COCO ground truth and results files
"""

from yolopc.detections import Detections
from yolopc.metrics.breakdown import (
    Evaluator,
    compute_metrics,
    format_metrics,
    metrics_for_json,
)
from yolopc.metrics.coco_files import (
    coco_results,
    evaluate_coco_files,
    load_coco_ground_truth,
    load_coco_results,
)
from yolopc.metrics.detection import Predictions

__all__ = [
    "metrics_for_json",
    "Evaluator",
    "Detections",
    "Predictions",
    "coco_results",
    "compute_metrics",
    "evaluate_coco_files",
    "format_metrics",
    "load_coco_ground_truth",
    "load_coco_results",
]
