"""SimOTA, YOLOv7's dynamic assignment (``ComputeLossOTA`` of its ``utils/loss.py``).

The static assignment of :func:`~yolopc.losses.assigner.assign_targets` proposes candidates:
for every target, up to 3 cells per matching anchor on every level. SimOTA then lets each image
choose among its candidates by what the network currently predicts:

1. cost of giving candidate prediction p to target t:
   ``BCE(sqrt(sigmoid(cls_p) * sigmoid(obj_p)), one_hot(class_t)) + 3 * -log(IoU(box_p, box_t))``,
   summed over the classes;
2. each target takes its ``k_t`` cheapest candidates, ``k_t = max(1, int(sum of its 10 largest
   IoUs))``: few positives while the boxes are poor, more as they improve;
3. a prediction taken by several targets stays with the cheapest one.

Any target of the image may take any candidate of the image, as in YOLOv7. Tea shoots are small
and similar in size, so the static rule makes every level propose a target (up to ~30
candidates); SimOTA keeps the few whose boxes fit it, mostly on the level that suits it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from yolopc.losses.assigner import LevelAssignment, assign_targets, split_by_level
from yolopc.losses.iou import box_iou
from yolopc.models.codec import decode_boxes

TOP_IOUS = 10
"""IoUs summed to estimate how many positives a target gets (``k_t``)."""
IOU_COST = 3.0
"""Weight of ``-log(IoU)`` against the class cost."""


@torch.no_grad()
def simota_assign(
    raw: Sequence[Tensor],
    boxes: Tensor,
    classes: Tensor,
    batch_idx: Tensor,
    anchors: Tensor,
    strides: Sequence[float],
    num_classes: int,
    anchor_t: float = 4.0,
) -> list[LevelAssignment]:
    """Assign targets to predictions by SimOTA.

    Args:
        raw: per level, (B, A, H_l, W_l, 5 + nc + ...) raw head outputs (read, not differentiated).
        boxes: (N, 4) target boxes, xyxy pixels of the input image.
        classes: (N,) class of each target.
        batch_idx: (N,) image of each target within the batch.
        anchors: (L, A, 2) anchor (w, h) per level, pixels.
        strides: (L,) pixels per cell of each level.
        num_classes: ``nc``.
        anchor_t: the candidate rule's anchor ratio threshold.

    Returns:
        One :class:`LevelAssignment` per level; every prediction learns at most one target.
    """
    device = boxes.device
    grid_sizes = [tuple(x.shape[2:4]) for x in raw]
    candidates = assign_targets(boxes, batch_idx, anchors, strides, grid_sizes, anchor_t)
    level = torch.cat([torch.full_like(c.target, i) for i, c in enumerate(candidates)])
    if not len(level):
        return candidates
    cells = torch.stack([level] + [torch.cat([getattr(c, name) for c in candidates])
                                   for name in ("image", "anchor", "grid_y", "grid_x")], 1)
    # one row per distinct prediction: a cell is often a candidate of several targets
    cells = torch.unique(cells, dim=0)
    p_level, p_image, p_anchor, p_y, p_x = cells.unbind(1)
    stride = torch.tensor([float(s) for s in strides], device=device)[p_level].unsqueeze(-1)
    pred = raw[0].new_empty((len(cells), raw[0].shape[-1]), dtype=torch.float32)
    for i, x in enumerate(raw):
        on_level = p_level == i
        pred[on_level] = x[p_image[on_level], p_anchor[on_level], p_y[on_level],
                           p_x[on_level]].float()
    grid_xy = torch.stack((p_x, p_y), dim=-1).float()
    pred_boxes = decode_boxes(pred[:, :4], grid_xy, anchors.to(device)[p_level, p_anchor],
                              stride)
    scores = (pred[:, 5:5 + num_classes].sigmoid() * pred[:, 4:5].sigmoid()).sqrt()

    chosen_pred, chosen_target = [], []
    for b in torch.unique(p_image):
        in_image = torch.nonzero(p_image == b).flatten()
        targets = torch.nonzero(batch_idx.to(device) == b).flatten()
        if not len(targets):
            continue
        iou = box_iou(boxes[targets].float(), pred_boxes[in_image])  # (T, P)
        k = iou.topk(min(TOP_IOUS, iou.shape[1]), dim=1).values.sum(1).int().clamp(min=1)
        one_hot = F.one_hot(classes[targets].long(), num_classes).float()  # (T, nc)
        p = scores[in_image].clamp(1e-6, 1 - 1e-6)  # (P, nc)
        cls_cost = -(one_hot @ p.log().T + (1 - one_hot) @ (1 - p).log().T)  # (T, P)
        cost = cls_cost + IOU_COST * -torch.log(iou + 1e-8)
        matching = torch.zeros_like(cost, dtype=torch.bool)
        for t in range(len(targets)):
            cheapest_k = cost[t].topk(min(int(k[t]), cost.shape[1]), largest=False).indices
            matching[t, cheapest_k] = True
        contested = matching.sum(0) > 1
        if contested.any():
            cheapest = cost[:, contested].argmin(0)
            matching[:, contested] = False
            matching[cheapest, torch.nonzero(contested).flatten()] = True
        t_index, p_index = torch.nonzero(matching, as_tuple=True)
        chosen_pred.append(in_image[p_index])
        chosen_target.append(targets[t_index])

    picked = torch.cat(chosen_pred) if chosen_pred else p_level.new_zeros(0)
    picked_target = torch.cat(chosen_target) if chosen_target else p_level.new_zeros(0)
    return split_by_level(p_level[picked], p_image[picked], p_anchor[picked], p_y[picked],
                          p_x[picked], picked_target, anchors.to(device), strides)
