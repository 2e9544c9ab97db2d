"""The settings of the training loss, in one place: :class:`LossConfig`.

:class:`~yolopc.losses.criterion.PoseCriterion` reads them; ``TrainConfig`` exposes each as a
``key=value`` setting of the same name (``box_weight=0.5``) and hands them over as
``TrainConfig.loss``. ``YOLOV7_LOSS`` holds YOLOv7-pose's own values (``recipe=yolov7``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from yolopc import schema


@dataclass(frozen=True)
class LossConfig:
    """Gains of the loss terms, the OKS loss sigmas and the target assignment.

    The total loss is ``box_weight * box + obj_weight * obj + cls_weight * cls + kpt_weight *
    (1 - OKS) + kpt_vis_weight * visibility BCE + kpt_l1_weight * keypoint L1``, each term
    a mean over its targets and summed over the batch (``losses.criterion``).
    """

    box_weight: float = 0.5
    obj_weight: float = 0.7
    cls_weight: float = 0.3
    kpt_weight: float = 0.10
    kpt_vis_weight: float = 0.3
    kpt_l1_weight: float = 1.0
    """Gain of the L1 keypoint term, ``(|dx| + |dy|) / sqrt(w * h)`` of the target box; 0
    leaves the term out."""
    kpt_loss_sigmas: tuple[float, ...] = schema.DEFAULT_KPT_LOSS_SIGMAS
    """(K,) per-slot sigma of the OKS loss (docs/design.md section 4)."""
    anchor_t: float = 4.0
    """The static assigner's anchor ratio threshold: a target matches an anchor whose width and
    height are each within this factor of its own."""
    assigner: str = "static"
    """Which predictions learn each shoot: ``static`` (YOLOv7-pose's anchor and cell rule),
    ``simota`` (YOLOv7's dynamic choice) or ``tal`` (task-aligned, as TOOD and YOLOv8)."""
    obj_target: str = "iou"
    """The objectness target of an assigned prediction: ``iou``, the plain IoU of its box, or
    ``box``, the box loss's own similarity (YOLOv7)."""

    def with_gain_scaling(self, num_levels: int, num_classes: int, imgsz: int) -> LossConfig:
        """YOLOv7's scaling of the gains by the number of levels, classes and the image size:
        box x 3/L, cls x nc/80 x 3/L, obj x (imgsz/640)^2 x 3/L."""
        return dataclasses.replace(
            self, box_weight=self.box_weight * 3 / num_levels,
            cls_weight=self.cls_weight * num_classes / 80 * 3 / num_levels,
            obj_weight=self.obj_weight * (imgsz / 640) ** 2 * 3 / num_levels)


LOSS_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(LossConfig))

YOLOV7_LOSS = LossConfig(box_weight=0.05, kpt_l1_weight=0.0, obj_target="box")
"""YOLOv7-pose's loss (``data/hyp.pose.yaml`` and ``utils/loss.py``): box 0.05, obj 0.7, cls
0.3, kpt 0.10, the visibility BCE at the cls gain, no L1 term, CIoU as objectness target."""
