"""Task-aligned assignment (Feng et al., "TOOD: Task-aligned One-stage Object Detection", ICCV
2021; the assigner of YOLOv6, PP-YOLOE and Ultralytics YOLOv8), on YOLO-PC's anchor-based head.

For every target, on every level and every anchor whose shape fits it (the anchor ratio rule of
:func:`~yolopc.losses.assigner.assign_targets`):

1. candidates are the cells that can reach the box centre: the head's centre offset spans
   ``(-0.5, 1.5)`` cells from a cell's corner, so the cell holding the centre, its neighbour on
   the nearer side in x, in y, and the diagonal one between them (TOOD's "cells inside the box"
   prior fits a head that predicts distances to the sides, which this one does not);
2. each candidate scores ``t = s ** alpha * u ** beta``: ``s`` its confidence for the target's
   class (``sigmoid(obj) * sigmoid(cls)``, what the predictor ranks by) and ``u`` the IoU of its
   decoded box with the target's;
3. the target takes its ``topk`` best-scoring candidates over all levels together;
4. a prediction taken by several targets stays with the one it overlaps most.

Only the choice of positives changes: the losses stay YOLOv7's (one-hot classes, objectness
towards the IoU), where TOOD's own loss also weights them by ``t``. While the boxes are poor
``u ** 6`` decides and the targets take the candidates whose boxes already fit; as the scores
grow the choice follows the predictions that are both confident and well placed.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from yolopc.losses.assigner import LevelAssignment, anchor_fits, split_by_level
from yolopc.losses.iou import bbox_iou
from yolopc.models.codec import decode_boxes

TOPK = 10
"""Positives per target (Ultralytics YOLOv8's ``topk``)."""
ALPHA = 0.5
"""Exponent of the class confidence in the alignment score."""
BETA = 6.0
"""Exponent of the IoU in the alignment score."""


@torch.no_grad()
def task_aligned_assign(
    raw: Sequence[Tensor],
    boxes: Tensor,
    classes: Tensor,
    batch_idx: Tensor,
    anchors: Tensor,
    strides: Sequence[float],
    num_classes: int,
    anchor_t: float = 4.0,
    topk: int = TOPK,
    alpha: float = ALPHA,
    beta: float = BETA,
) -> list[LevelAssignment]:
    """Assign targets to predictions by their task-aligned score.

    Args:
        raw: per level, (B, A, H_l, W_l, 5 + nc + ...) raw head outputs (read, not differentiated).
        boxes: (N, 4) target boxes, xyxy pixels of the input image.
        classes: (N,) class of each target.
        batch_idx: (N,) image of each target within the batch.
        anchors: (L, A, 2) anchor (w, h) per level, pixels.
        strides: (L,) pixels per cell of each level.
        num_classes: ``nc``.
        anchor_t: the largest allowed ratio between a target's and an anchor's side.
        topk: positives per target at most.
        alpha, beta: exponents of the confidence and the IoU in the score.

    Returns:
        One :class:`LevelAssignment` per level; every prediction learns at most one target.
    """
    device = boxes.device
    boxes, classes = boxes.float(), classes.long().to(device)
    batch_idx = batch_idx.long().to(device)
    anchors = torch.as_tensor(anchors, dtype=torch.float32, device=device)
    found = [_candidates(x, level, boxes, classes, batch_idx, anchors[level], float(strides[level]),
                         num_classes, anchor_t) for level, x in enumerate(raw)]
    columns = [torch.cat(parts) for parts in zip(*found)]
    level, image, anchor, grid_y, grid_x, target, score, iou = columns
    if len(target):
        metric = score.clamp(min=0).pow(alpha) * iou.clamp(min=0).pow(beta)
        keep = _top_per_group(target, metric, topk)
        level, image, anchor, grid_y, grid_x, target, iou = (
            c[keep] for c in (level, image, anchor, grid_y, grid_x, target, iou))
        keys = torch.stack((level, image, anchor, grid_y, grid_x), 1)
        keep = _top_per_group(torch.unique(keys, dim=0, return_inverse=True)[1], iou, 1)
        level, image, anchor, grid_y, grid_x, target = (
            c[keep] for c in (level, image, anchor, grid_y, grid_x, target))
    return split_by_level(level, image, anchor, grid_y, grid_x, target, anchors, strides)


def _candidates(x: Tensor, level: int, boxes: Tensor, classes: Tensor, batch_idx: Tensor,
                anchors: Tensor, stride: float, num_classes: int, anchor_t: float
                ) -> tuple[Tensor, ...]:
    """The candidates of one level: (level, image, anchor, grid_y, grid_x, target) int64 and
    (score, iou) float32, all (P,). ``anchors``: (A, 2) pixels."""
    height, width = x.shape[2:4]
    device = boxes.device
    cells = boxes / stride  # (N, 4) xyxy cells
    size = cells[:, 2:] - cells[:, :2]
    anchor, target = anchor_fits(size, anchors / stride, anchor_t).nonzero(as_tuple=True)

    centre = (cells[target, :2] + cells[target, 2:]) / 2  # (P, 2) x first
    fraction = centre - centre.floor()
    nearer = torch.where(fraction < 0.5, -1, 1) * (fraction != 0.5)  # (P, 2) side, 0 if none
    shifts = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1]], device=device)  # x, y, both
    xy = centre.floor().long()[:, None] + shifts[None] * nearer.long()[:, None]  # (P, 4, 2)
    on_map = ((xy >= 0) & (xy < torch.tensor([width, height], device=device))).all(-1)
    distinct = ((shifts[None] == 0) | (nearer[:, None] != 0)).all(-1)  # (P, 4): no side, no cell
    pair, corner = (on_map & distinct).nonzero(as_tuple=True)
    anchor, target = anchor[pair], target[pair]
    grid_x, grid_y = xy[pair, corner, 0], xy[pair, corner, 1]

    image = batch_idx[target]
    pred = x[image, anchor, grid_y, grid_x].float()  # (P, NO)
    grid_xy = torch.stack((grid_x, grid_y), dim=-1).float()
    pred_box = decode_boxes(pred[:, :4], grid_xy, anchors[anchor] / stride, 1.0)
    iou = bbox_iou(pred_box, cells[target], "iou")
    class_logit = pred[:, 5:5 + num_classes].gather(1, classes[target, None]).squeeze(1)
    score = pred[:, 4].sigmoid() * class_logit.sigmoid()
    return (torch.full_like(target, level), image, anchor, grid_y, grid_x, target, score, iou)


def _top_per_group(group: Tensor, value: Tensor, k: int) -> Tensor:
    """Indices of the ``k`` largest ``value`` of every ``group`` id (ties: the first). (P,)."""
    order = torch.sort(value, descending=True, stable=True).indices
    order = order[torch.sort(group[order], stable=True).indices]  # by group, best first
    sorted_group = group[order]
    first = torch.ones_like(sorted_group, dtype=torch.bool)
    first[1:] = sorted_group[1:] != sorted_group[:-1]
    start = torch.cummax(torch.where(first, torch.arange(len(order), device=group.device), 0),
                         dim=0).values
    rank = torch.arange(len(order), device=group.device) - start
    return order[rank < k]
