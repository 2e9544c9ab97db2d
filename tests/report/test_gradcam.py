"""Grad-CAM: the heat of a network trained to find one bright square lies on the square."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.report.gradcam import grad_cam, pose_target

SIDE, SQUARE = 48, 10


def squares(count: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3, 48, 48) dim noise with one bright 10 x 10 square each, and its (N, 1, 24, 24)
    mask at half resolution."""
    images = torch.rand(count, 3, SIDE, SIDE, generator=generator) * 0.3
    masks = torch.zeros(count, 1, SIDE // 2, SIDE // 2)
    corners = torch.randint(0, SIDE - SQUARE, (count, 2), generator=generator)
    for i, (y, x) in enumerate(corners.tolist()):
        images[i, :, y:y + SQUARE, x:x + SQUARE] = 0.9
        masks[i, 0, y // 2:(y + SQUARE) // 2, x // 2:(x + SQUARE) // 2] = 1.0
    return images, masks


def test_heat_of_a_square_finder_is_on_the_square() -> None:
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    # 16 channels and 150 steps: trained this way on seeds 0-5, every map's mean heat on the
    # square was over 140 times that off it
    features = nn.Sequential(nn.Conv2d(3, 16, 3, padding=1), nn.ReLU(),
                             nn.Conv2d(16, 16, 3, stride=2, padding=1), nn.ReLU())
    model = nn.Sequential(features, nn.Conv2d(16, 1, 1))
    optimiser = torch.optim.Adam(model.parameters(), lr=0.01)
    for _ in range(150):
        images, masks = squares(16, generator)
        loss = nn.functional.binary_cross_entropy_with_logits(model(images), masks)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    images, masks = squares(8, generator)
    heat = grad_cam(model, features, images, lambda out: out.sigmoid().sum())
    assert heat.shape == (8, SIDE, SIDE) and heat.min() >= 0 and heat.max() == pytest.approx(1)
    square = images[:, 0].numpy() > 0.8
    for h, inside in zip(heat, square):
        peak = np.unravel_index(np.argmax(h), h.shape)
        assert inside[peak]  # the hottest pixel is on the square
        assert h[inside].mean() > 3 * h[~inside].mean()


def test_targets_of_the_pose_network() -> None:
    torch.manual_seed(0)
    model = YOLOPose(preset("yolo-pc-n"))
    images = torch.rand(2, 3, 128, 128)
    for what in ("objectness", "picking_point"):
        heat = grad_cam(model, model.neck.outputs[0], images, pose_target(0, what))
        assert heat.shape == (2, 128, 128) and np.isfinite(heat).all()
        assert heat.max() == pytest.approx(1.0)
    assert all(p.grad is None for p in model.parameters())  # no gradient left behind
    with pytest.raises(ValueError, match="picking_point"):
        pose_target(0, "stem_top")
