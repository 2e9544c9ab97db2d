"""The training loss of YOLO-PC: YOLOv7-pose's, with class-aware keypoints.

For each output level ``l``, :func:`~yolopc.losses.assigner.assign_targets` picks the
predictions that learn each target. Over those M_l predictions:

- ``box``: mean of ``1 - bbox_iou(pred, target, box_loss)`` (CIoU, or EIoU for YOLO-PC);
- ``cls``: BCE of the class logits against the one-hot class, mean over M_l x nc;
- ``kpt``: the OKS loss ``1 - exp(-d^2 / (2 * s * (2 * sigma_k)^2))``, with ``d`` the distance
  between predicted and labelled keypoint, ``s`` the target box's area ``w * h`` (both in cells;
  ``d^2 / s`` does not depend on the unit) and ``sigma_k`` the slot's ``kpt_loss_sigmas``, mean
  over the *labelled* slots: those the target's class owns and that carry a visibility > 0.
  This is COCO's OKS, as in docs/design.md section 4; YOLOv7-pose's code divides ``d^2`` by
  ``4 * s * sigma^2`` instead, half the denominator;
- ``kpt_vis``: BCE of the keypoint confidence logits, towards 1 on labelled slots and 0 on
  owned but unlabelled ones, mean over the *owned* slots. A slot the class does not own
  (Bud1's ``leaf2_top`` and ``leaf2_base``) gets no loss of any kind;
- ``kpt_l1`` (only when ``kpt_l1_weight > 0``): mean over labelled slots of
  ``(|dx| + |dy|) / sqrt(s)``, a direct pull on the keypoints that helps early training.

and over every prediction of the level, ``obj``: BCE of the objectness logits against 0,
except at assigned predictions, whose target is their box similarity or IoU (``obj_target``;
detached, clamped to >= 0), times the level's balance weight. Each term is summed over
levels, multiplied by its weight, and the total is multiplied by the batch size, as in YOLOv5
and YOLOv7.

Everything is computed in float32, autocast or not, on the device of the raw outputs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import Tensor

from yolopc import schema
from yolopc.losses.assigner import LevelAssignment, assign_targets
from yolopc.losses.config import LOSS_FIELDS, LossConfig
from yolopc.losses.iou import IOU_KINDS, bbox_iou
from yolopc.losses.simota import simota_assign
from yolopc.losses.task_aligned import task_aligned_assign
from yolopc.models.codec import decode_boxes, decode_keypoints

if TYPE_CHECKING:
    from yolopc.models.yolo_pose import YOLOPose


ASSIGNERS = ("static", "simota", "tal")


def default_balance(num_levels: int) -> list[float]:
    """Objectness weight per level, finest first: YOLOv5's ``[4, 1, 0.4]`` for three levels,
    else its P3-P7 weights ``[4, 1, 0.25, 0.06, 0.02]`` cut to ``num_levels``."""
    if num_levels == 3:
        return [4.0, 1.0, 0.4]
    if num_levels > 5:
        raise ValueError(f"no default objectness balance for {num_levels} levels; pass balance")
    return [4.0, 1.0, 0.25, 0.06, 0.02][:num_levels]


class PoseCriterion:
    """Raw head outputs and a batch of targets -> the training loss and its named parts.

    The geometry comes from ``model``, or from ``anchors`` and ``strides`` when there is none;
    the gains, sigmas and assignment from ``loss`` (:class:`~yolopc.losses.config.LossConfig`,
    whose defaults are the training defaults; ``YOLOV7_LOSS`` is YOLOv7-pose's), with any of its
    fields given as keywords replacing it (``PoseCriterion(model, kpt_l1_weight=0)``).

    Args:
        model: a :class:`~yolopc.models.yolo_pose.YOLOPose` (not a DDP wrapper). Its
            ``anchors`` buffer is read at every call, so ``set_anchors`` and ``.to(device)``
            after building the criterion are followed; ``strides``, ``config.num_classes``,
            ``config.num_keypoints`` and ``config.box_loss`` are read once.
        anchors: (L, A, 2) anchor (w, h) per level, pixels; only without ``model``.
        strides: (L,) pixels per cell of each level; only without ``model``.
        num_classes, num_keypoints: ``nc`` and ``K``; the model's, else 2 and 6.
        box_loss: the box similarity, one of ``iou``, ``giou``, ``diou``, ``ciou``, ``eiou``;
            the model's ``config.box_loss``, else ``ciou``.
        loss: the loss settings; ``LossConfig()`` when None.
        balance: (L,) objectness weight per level; :func:`default_balance` when None.
        class_keypoint_mask: (nc, K) whether each class owns each slot.
        loss_settings: :class:`LossConfig` fields replacing those of ``loss``. The assigners
            (``loss.assigner``): ``static``, YOLOv7-pose's rule (every cell near the centre
            with a fitting anchor, on every level:
            :func:`~yolopc.losses.assigner.assign_targets`), ``simota``, YOLOv7's dynamic
            choice among those cells by the current predictions
            (:func:`~yolopc.losses.simota.simota_assign`), or ``tal``, the task-aligned choice
            of TOOD and YOLOv8 among the cells that can reach each box centre, on every level
            (:func:`~yolopc.losses.task_aligned.task_aligned_assign`). The objectness target
            (``loss.obj_target``): ``box``, the box loss's similarity (YOLOv7: CIoU; for EIoU
            presets EIoU), or ``iou``, the plain IoU. EIoU's width and height penalties make it
            negative for most early predictions (at initialisation half the stride-8 and 95%
            of the stride-16 positives of ``yolo-pc-n``), so with ``box`` those positives learn
            an objectness of 0.

    After each call, ``last_assignments`` holds the assignment of that batch, one
    :class:`~yolopc.losses.assigner.LevelAssignment` per level, and ``last_stats`` its counts:
    ``pos/P3`` .. ``pos/P6``, the predictions assigned per target at each level (stride 2^n).
    """

    def __init__(
        self,
        model: YOLOPose | None = None,
        loss: LossConfig | None = None,
        *,
        anchors: Tensor | None = None,
        strides: Sequence[float] | Tensor | None = None,
        num_classes: int | None = None,
        num_keypoints: int | None = None,
        box_loss: str | None = None,
        balance: Sequence[float] | None = None,
        class_keypoint_mask: Sequence[Sequence[bool]] = schema.CLASS_KEYPOINT_MASK,
        **loss_settings: Any,
    ) -> None:
        unknown = sorted(set(loss_settings) - set(LOSS_FIELDS))
        if unknown:
            raise TypeError(f"unknown loss settings {unknown}; LossConfig has {LOSS_FIELDS}")
        loss = dataclasses.replace(loss or LossConfig(), **loss_settings)
        self.loss = loss
        if (model is None) == (anchors is None or strides is None):
            raise ValueError("pass either a model or both anchors and strides")
        if model is not None:
            anchors, strides = model.anchors, model.strides.tolist()
            fallback = (model.config.num_classes, model.config.num_keypoints,
                        model.config.box_loss)
        else:
            fallback = (schema.NUM_CLASSES, schema.NUM_KEYPOINTS, "ciou")
        given = (num_classes, num_keypoints, box_loss)
        self.num_classes, self.num_keypoints, self.box_loss = (
            value if value is not None else default for value, default in zip(given, fallback)
        )
        self.model = model
        self._anchors = torch.as_tensor(anchors)
        self.strides = [float(s) for s in strides]
        if self.box_loss not in IOU_KINDS:
            raise ValueError(f"unknown box_loss {self.box_loss!r}; choose one of {IOU_KINDS}")
        num_levels = len(self.strides)
        if self._anchors.ndim != 3 or self._anchors.shape[0] != num_levels:
            raise ValueError(
                f"anchors must be ({num_levels}, A, 2), got {tuple(self._anchors.shape)}"
            )
        self.sigmas = torch.tensor(loss.kpt_loss_sigmas, dtype=torch.float32)
        self.owned = torch.tensor(class_keypoint_mask, dtype=torch.bool)
        nc, k = self.num_classes, self.num_keypoints
        if self.sigmas.shape != (k,) or self.owned.shape != (nc, k):
            raise ValueError(
                f"expected {k} sigmas and a ({nc}, {k}) class keypoint mask, got "
                f"{tuple(self.sigmas.shape)} and {tuple(self.owned.shape)}"
            )
        self.anchor_t = loss.anchor_t
        if loss.assigner not in ASSIGNERS:
            raise ValueError(f"unknown assigner {loss.assigner!r}; choose one of {ASSIGNERS}")
        self.assigner = loss.assigner
        if loss.obj_target not in ("box", "iou"):
            raise ValueError(f"obj_target {loss.obj_target!r}: use box or iou")
        self.obj_target = loss.obj_target
        self.balance = list(balance) if balance is not None else default_balance(num_levels)
        if len(self.balance) != num_levels:
            raise ValueError(f"balance needs {num_levels} values, got {len(self.balance)}")
        self.gains = {"box": loss.box_weight, "obj": loss.obj_weight, "cls": loss.cls_weight,
                      "kpt": loss.kpt_weight, "kpt_vis": loss.kpt_vis_weight}
        if loss.kpt_l1_weight > 0:
            self.gains["kpt_l1"] = loss.kpt_l1_weight
        self.last_stats: dict[str, float] = {}
        self.last_assignments: list[LevelAssignment] = []

    @property
    def anchors(self) -> Tensor:
        """(L, A, 2) anchors (w, h) pixels: the model's current ones, if built from a model."""
        return self.model.anchors if self.model is not None else self._anchors

    def __call__(
        self, raw: Sequence[Tensor], batch: dict[str, Any]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Compute the loss.

        Args:
            raw: one (B, A, H_l, W_l, 5 + nc + 3K) raw head output per level (see
                :mod:`yolopc.models.codec`), in any float dtype.
            batch: the loader's batch; used are ``batch_idx`` (N,), ``classes`` (N,),
                ``boxes`` (N, 4) xyxy pixels of the input image and ``keypoints`` (N, K, 3)
                (x, y pixels, visibility 0/1/2). They are moved to the outputs' device.

        Returns:
            ``(total, items)``: ``total`` the scalar float32 loss to back-propagate,
            ``batch_size * sum(items.values())``; ``items`` the weighted terms, detached
            float32 scalars: ``box``, ``obj``, ``cls``, ``kpt``, ``kpt_vis``, and ``kpt_l1``
            when ``loss.kpt_l1_weight > 0``.
        """
        if len(raw) != len(self.strides):
            raise ValueError(f"expected {len(self.strides)} output levels, got {len(raw)}")
        device = raw[0].device
        with torch.autocast(device.type, enabled=False):
            raw = [x.float() for x in raw]
            boxes = batch["boxes"].to(device, torch.float32)
            classes = batch["classes"].to(device).long()
            keypoints = batch["keypoints"].to(device, torch.float32)
            batch_idx, anchors = batch["batch_idx"].to(device), self.anchors.to(device)
            if self.assigner == "simota":
                assignments = simota_assign(raw, boxes, classes, batch_idx, anchors,
                                            self.strides, self.num_classes, self.anchor_t)
            elif self.assigner == "tal":
                assignments = task_aligned_assign(raw, boxes, classes, batch_idx, anchors,
                                                  self.strides, self.num_classes, self.anchor_t)
            else:
                assignments = assign_targets(boxes, batch_idx, anchors, self.strides,
                                             [x.shape[2:4] for x in raw], self.anchor_t)
            self.last_assignments = assignments
            targets = max(len(boxes), 1)
            self.last_stats = {f"pos/P{round(math.log2(stride))}": len(found.target) / targets
                               for stride, found in zip(self.strides, assignments)}
            terms = {name: raw[0].new_zeros(()) for name in self.gains}
            for level, (x, found) in enumerate(zip(raw, assignments)):
                obj_target = torch.zeros_like(x[..., 4])
                if len(found.target):
                    level_terms, similarity = self._matched_losses(
                        x, found, self.strides[level], boxes, classes, keypoints
                    )
                    for name, value in level_terms.items():
                        terms[name] = terms[name] + value
                    obj_target[found.image, found.anchor, found.grid_y, found.grid_x] = (
                        similarity.detach().clamp(min=0)
                    )
                obj = F.binary_cross_entropy_with_logits(x[..., 4], obj_target)
                terms["obj"] = terms["obj"] + self.balance[level] * obj

            items = {name: self.gains[name] * value for name, value in terms.items()}
            total = raw[0].shape[0] * sum(items.values())
        return total, {name: value.detach() for name, value in items.items()}

    def _matched_losses(
        self,
        x: Tensor,
        found: LevelAssignment,
        stride: float,
        boxes: Tensor,
        classes: Tensor,
        keypoints: Tensor,
    ) -> tuple[dict[str, Tensor], Tensor]:
        """The box, class and keypoint losses of one level's M assigned predictions.

        Returns the per-term means and the (M,) objectness targets before clamping: the box
        loss's similarity, or the plain IoU with ``obj_target="iou"``.
        """
        nc, k = self.num_classes, self.num_keypoints
        pred = x[found.image, found.anchor, found.grid_y, found.grid_x]  # (M, NO)
        box_raw, cls_logit, kpt_raw = pred[:, :4], pred[:, 5:5 + nc], pred[:, 5 + nc:]
        kpt_raw = kpt_raw.unflatten(-1, (k, 3))
        grid_xy = torch.stack((found.grid_x, found.grid_y), dim=-1).float()  # (M, 2) cells

        # Everything in cells of this level: stride 1, anchors and targets divided by the stride.
        target_box = boxes[found.target] / stride  # (M, 4)
        pred_box = decode_boxes(box_raw, grid_xy, found.anchor_wh, 1.0)
        similarity = bbox_iou(pred_box, target_box, self.box_loss)
        terms = {"box": (1 - similarity).mean()}
        if self.obj_target == "iou" and self.box_loss != "iou":
            similarity = bbox_iou(pred_box.detach(), target_box, "iou")

        target_cls = classes[found.target]
        one_hot = F.one_hot(target_cls, nc).float()
        terms["cls"] = F.binary_cross_entropy_with_logits(cls_logit, one_hot)

        owned = self.owned.to(x.device)[target_cls]  # (M, K)
        target_kpt = keypoints[found.target]  # (M, K, 3)
        labelled = owned & (target_kpt[..., 2] > 0)
        labelled_f, owned_f = labelled.float(), owned.float()
        area = (target_box[:, 2:] - target_box[:, :2]).prod(dim=-1, keepdim=True)  # (M, 1)
        offset = decode_keypoints(kpt_raw[..., :2], grid_xy, 1.0) - target_kpt[..., :2] / stride
        d2 = offset.pow(2).sum(dim=-1)  # (M, K) cells^2
        sigmas = self.sigmas.to(x.device)
        oks = torch.exp(-d2 / (2 * area * (2 * sigmas) ** 2 + 1e-9))
        terms["kpt"] = ((1 - oks) * labelled_f).sum() / labelled_f.sum().clamp(min=1)
        vis = F.binary_cross_entropy_with_logits(kpt_raw[..., 2], labelled_f, reduction="none")
        terms["kpt_vis"] = (vis * owned_f).sum() / owned_f.sum().clamp(min=1)
        if "kpt_l1" in self.gains:
            l1 = offset.abs().sum(dim=-1) / (area.sqrt() + 1e-9)
            terms["kpt_l1"] = (l1 * labelled_f).sum() / labelled_f.sum().clamp(min=1)
        return terms, similarity


def training_criterion(model: YOLOPose, loss: LossConfig, imgsz: int,
                       gain_scaling: bool = False) -> PoseCriterion:
    """The criterion that training builds for ``model``: ``loss``, with the gains scaled as
    YOLOv7 scales them (:meth:`LossConfig.with_gain_scaling`) when ``gain_scaling``."""
    if gain_scaling:
        loss = loss.with_gain_scaling(len(model.strides), model.config.num_classes, imgsz)
    return PoseCriterion(model, loss, box_loss=model.config.box_loss)
