"""Raw head outputs and a flat view of assignments, shared by the assigners' tests."""

from __future__ import annotations

import torch

STRIDES = (8, 16)
GRIDS = [(8, 8), (4, 4)]  # a 64 x 64 input
NC, K = 2, 6


def zero_outputs(batch: int = 1) -> list[torch.Tensor]:
    """Raw outputs that decode, at every cell, to an anchor-sized box centred in the cell."""
    return [torch.zeros(batch, 3, h, w, 5 + NC + 3 * K) for h, w in GRIDS]


def rows(assignments) -> list[tuple[int, ...]]:
    """(level, image, anchor, grid_y, grid_x, target) of every assigned prediction."""
    out = []
    for level, found in enumerate(assignments):
        stacked = torch.stack((found.image, found.anchor, found.grid_y, found.grid_x,
                               found.target), 1)
        out += [(level, *row) for row in stacked.tolist()]
    return out
