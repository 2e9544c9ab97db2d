"""YOLOv7-pose target assignment: which predictions learn each ground-truth shoot.

At every output level, independently:

1. the targets are scaled to grid units (cells of that level);
2. a target matches an anchor when neither its width nor its height is more than
   ``anchor_t`` times, or less than ``1 / anchor_t`` times, the anchor's:
   ``max(r, 1 / r) < anchor_t`` for both ``r = w / w_anchor`` and ``r = h / h_anchor``;
3. each (target, anchor) match is predicted from the cell holding the target's centre and
   from its two neighbours nearest to the centre: the left or right neighbour (whichever side
   of the cell's middle the centre lies on) and the upper or lower one. A neighbour is used only
   when the centre is more than one cell from that edge of the map, and cells are clamped to
   the map.

So a target gets up to 3 cells for each anchor it matches on each level. The head's box
centre reaches ``(-0.5, 1.5)`` cells from a cell's corner and its size ``(0, 4)`` anchors, so
every assigned prediction can represent its target exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

NEIGHBOUR_OFFSET = 0.5
"""A neighbour cell is used when the centre lies within this many cells of the shared edge."""


class LevelAssignment(NamedTuple):
    """The M predictions of one output level that learn a target, and the targets they learn.

    Prediction ``m`` is ``raw[level][image[m], anchor[m], grid_y[m], grid_x[m]]`` and learns
    target ``target[m]`` (an index into the batch's N targets). All (M,) int64, except
    ``anchor_wh`` (M, 2): the width and height of anchor ``anchor[m]``, in cells of the level.
    """

    image: Tensor
    anchor: Tensor
    grid_y: Tensor
    grid_x: Tensor
    target: Tensor
    anchor_wh: Tensor


# Cell offsets subtracted from the centre: the centre cell, then the left, upper, right and
# lower neighbours (x first).
_OFFSETS = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]]) * NEIGHBOUR_OFFSET


def anchor_fits(size: Tensor, anchor_wh: Tensor, anchor_t: float) -> Tensor:
    """(A, N) whether each target fits each anchor: neither side more than ``anchor_t`` times,
    or less than ``1 / anchor_t`` times, the anchor's. ``size``: (N, 2) and ``anchor_wh``:
    (A, 2) target and anchor (w, h), in the same unit."""
    ratio = size[None] / anchor_wh[:, None]  # (A, N, 2)
    return torch.maximum(ratio, 1 / ratio).amax(dim=-1) < anchor_t


def split_by_level(level: Tensor, image: Tensor, anchor: Tensor, grid_y: Tensor, grid_x: Tensor,
                   target: Tensor, anchors: Tensor, strides: Sequence[float] | Tensor
                   ) -> list[LevelAssignment]:
    """Chosen predictions of every level at once, ``(P,)`` int64 each with its ``level``, ->
    one :class:`LevelAssignment` per level. ``anchors``: (L, A, 2) pixels."""
    anchors = torch.as_tensor(anchors, dtype=torch.float32, device=level.device)
    assignments = []
    for i in range(len(anchors)):
        on = level == i
        assignments.append(LevelAssignment(
            image=image[on], anchor=anchor[on], grid_y=grid_y[on], grid_x=grid_x[on],
            target=target[on], anchor_wh=anchors[i, anchor[on]] / float(strides[i])))
    return assignments


def assign_targets(
    boxes: Tensor,
    batch_idx: Tensor,
    anchors: Tensor,
    strides: Sequence[float] | Tensor,
    grid_sizes: Sequence[tuple[int, int]],
    anchor_t: float = 4.0,
) -> list[LevelAssignment]:
    """Assign targets to (image, anchor, cell) predictions on every output level.

    Args:
        boxes: (N, 4) target boxes, xyxy pixels of the network's input image.
        batch_idx: (N,) image of each target within the batch.
        anchors: (L, A, 2) anchor (w, h) per level, pixels.
        strides: (L,) pixels per cell of each level.
        grid_sizes: (H_l, W_l) of each level's feature map, cells.
        anchor_t: the largest allowed ratio between a target's and an anchor's side.

    Returns:
        One :class:`LevelAssignment` per level. A target can appear several times in a level
        (several anchors, several cells); an empty batch gives empty assignments.
    """
    device = boxes.device
    boxes = boxes.float()
    anchors = torch.as_tensor(anchors, dtype=torch.float32, device=device)
    offsets = _OFFSETS.to(device)
    assignments = []
    for level, (height, width) in enumerate(grid_sizes):
        stride = float(strides[level])
        level_anchors = anchors[level] / stride  # (A, 2) cells
        centre = (boxes[:, :2] + boxes[:, 2:]) / (2 * stride)  # (N, 2) cells
        size = (boxes[:, 2:] - boxes[:, :2]) / stride  # (N, 2) cells

        anchor, target = anchor_fits(size, level_anchors, anchor_t).nonzero(as_tuple=True)

        xy = centre[target]  # (P, 2), x first
        xy_from_far_edge = torch.tensor([width, height], device=device) - xy
        left_up = (xy % 1 < NEIGHBOUR_OFFSET) & (xy > 1)  # (P, 2): use left / upper neighbour
        right_down = (xy_from_far_edge % 1 < NEIGHBOUR_OFFSET) & (xy_from_far_edge > 1)
        use = torch.cat((torch.ones_like(left_up[:, :1]), left_up, right_down), dim=1).T  # (5, P)
        which, pair = use.nonzero(as_tuple=True)

        cell = (xy[pair] - offsets[which]).floor().long()
        grid_x = cell[:, 0].clamp(0, width - 1)
        grid_y = cell[:, 1].clamp(0, height - 1)
        anchor, target = anchor[pair], target[pair]
        assignments.append(LevelAssignment(
            image=batch_idx.to(device)[target].long(),
            anchor=anchor,
            grid_y=grid_y,
            grid_x=grid_x,
            target=target,
            anchor_wh=level_anchors[anchor],
        ))
    return assignments
