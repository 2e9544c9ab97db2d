"""The keypoint refiner: a no-op until trained, shifts in pixels, learns a known offset."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from yolopc.models.codec import PoseCodec
from yolopc.models.refine import KeypointRefiner
from yolopc.models.yolo_pose import YOLOPose, preset


def _pair() -> tuple[YOLOPose, YOLOPose]:
    torch.manual_seed(0)
    base = YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=0)).eval()
    refined = YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=16, kpt_refine_top=0)).eval()
    result = refined.load_state_dict(base.state_dict(), strict=False)
    assert result.unexpected_keys == []
    assert result.missing_keys and all(k.startswith("refiner.") for k in result.missing_keys)
    return base, refined


def test_new_refiner_changes_nothing_and_keeps_the_layout() -> None:
    base, refined = _pair()
    images = torch.rand(2, 3, 128, 160)
    with torch.no_grad():
        before, after = base(images), refined(images)
        first = refined(images, channels_first=True)
    for a, b, c in zip(before, after, first):
        assert a.shape == b.shape
        torch.testing.assert_close(a, b)
        torch.testing.assert_close(b, c.permute(0, 1, 3, 4, 2))


def test_shift_is_in_pixels_at_every_level() -> None:
    """An MLP output of (1, -0.5) moves every keypoint by (reach, -reach / 2) pixels, boxes
    and scores unchanged, whatever level the candidate comes from."""
    base, refined = _pair()
    with torch.no_grad():
        refined.refiner.mlp.bias2[..., 0] = 1.0
        refined.refiner.mlp.bias2[..., 1] = -0.5
        images = torch.rand(1, 3, 128, 128)
        codec = PoseCodec(refined.strides.tolist(), refined.anchors)
        before, after = codec.decode(base(images)), codec.decode(refined(images))
    reach = refined.refiner.reach
    shift = after["keypoints"][..., :2] - before["keypoints"][..., :2]
    torch.testing.assert_close(shift[..., 0], torch.full_like(shift[..., 0], reach))
    torch.testing.assert_close(shift[..., 1], torch.full_like(shift[..., 1], -reach / 2))
    torch.testing.assert_close(after["boxes"], before["boxes"])
    torch.testing.assert_close(after["keypoints"][..., 2], before["keypoints"][..., 2])


def test_refiner_learns_to_move_keypoints_onto_a_bright_dot() -> None:
    """A keypoint placed 3 px left of a bright dot, wherever the dot is: the refiner reads the
    fine map there and learns the shift (the head's own output is frozen)."""
    torch.manual_seed(0)
    refiner = KeypointRefiner(in_channels=3, channels=16, num_classes=1, num_keypoints=1,
                              strides=(8.0,))
    optimiser = torch.optim.Adam(refiner.parameters(), lr=0.01)

    def batch() -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        images = torch.zeros(8, 3, 64, 64)
        dots = torch.randint(12, 52, (8, 2))
        raw = torch.zeros(8, 1, 8, 8, 5 + 1 + 3)
        for i, (x, y) in enumerate(dots.tolist()):
            images[i, :, y - 1:y + 2, x - 1:x + 2] = 1.0
            # every cell's keypoint at (x - 3, y): raw = (px / 8 + 0.5 - cell) / 2
            cells = torch.arange(8.0)
            raw[i, 0, :, :, 6] = ((x - 3) / 8 + 0.5 - cells)[None, :] / 2
            raw[i, 0, :, :, 7] = ((y / 8 + 0.5 - cells) / 2)[:, None]
        stride4 = torch.nn.functional.avg_pool2d(images, 4)
        return [raw], stride4, dots.float()

    def error(raw: torch.Tensor, dots: torch.Tensor) -> torch.Tensor:
        cells = torch.arange(8.0)
        px = (raw[..., 6] * 2 - 0.5 + cells[None, None, None, :]) * 8
        py = (raw[..., 7] * 2 - 0.5 + cells[None, None, :, None]) * 8
        return ((px - dots[:, 0, None, None, None]).abs()
                + (py - dots[:, 1, None, None, None]).abs()).mean()

    raw, stride4, dots = batch()
    start = error(refiner(raw, stride4)[0], dots).item()
    assert start == pytest.approx(3.0, abs=1e-4)
    for _ in range(300):
        raw, stride4, dots = batch()
        loss = error(refiner(raw, stride4)[0], dots)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    raw, stride4, dots = batch()
    with torch.no_grad():
        assert error(refiner(raw, stride4)[0], dots).item() < 1.0  # 0.03 px after 300 steps


def test_negative_channels_is_refused() -> None:
    with pytest.raises(ValueError, match="kpt_refine"):
        YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=-1))


def test_patch_samples_a_grid_one_fine_cell_apart() -> None:
    """With ``patch=3`` the MLP reads the fine map at the keypoint and at the eight points
    4 px around it: on a map whose value is each cell's x pixel, the nine samples are the
    keypoint's x plus -4, 0 or 4."""
    refiner = KeypointRefiner(in_channels=1, channels=1, num_classes=1, num_keypoints=1,
                              strides=(8.0,), patch=3)
    refiner.fine = torch.nn.Identity()
    seen = []
    refiner.mlp.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0]))
    centres = torch.arange(16.0) * 4 + 2  # x pixel of each stride-4 cell of a 64 px image
    stride4 = centres.view(1, 1, 1, 16).expand(1, 1, 16, 16).contiguous()
    raw = torch.zeros(1, 1, 8, 8, 5 + 1 + 3)
    cells = torch.arange(8.0)
    raw[0, 0, :, :, 6] = ((27.0 / 8 + 0.5 - cells) / 2)[None, :]  # every keypoint at x = 27
    raw[0, 0, :, :, 7] = ((30.0 / 8 + 0.5 - cells) / 2)[:, None]  # and y = 30
    with torch.no_grad():
        refiner([raw], stride4)
    samples = seen[0].reshape(-1, 9)  # (candidates, 3 x 3 points)
    expected = torch.tensor([23.0, 27.0, 31.0] * 3)
    torch.testing.assert_close(samples, expected.expand_as(samples))


def test_even_patch_is_refused() -> None:
    with pytest.raises(ValueError, match="kpt_refine_patch"):
        YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=16, kpt_refine_patch=2))


def test_nano_alone_carries_the_refiner_and_older_checkpoints_keep_none() -> None:
    """The nano refines its top 500 candidates (R38 in docs/keypoints.md); the paper's presets
    keep the paper's head; a config saved before the option (no ``kpt_refine`` key), such as
    the shipped ``yolo-pc-n-synth``, builds without one."""
    from yolopc.models.yolo_pose import ModelConfig

    nano = preset("yolo-pc-n")
    assert (nano.kpt_refine, nano.kpt_refine_top, nano.kpt_refine_patch) == (32, 500, 1)
    assert isinstance(YOLOPose(nano).refiner, KeypointRefiner)
    for name in ("yolo-pc", "yolo-pc-s", "yolov7-w6-pose"):
        assert preset(name).kpt_refine == 0 and YOLOPose(preset(name)).refiner is None
    old = nano.to_dict()
    del old["kpt_refine"], old["kpt_refine_patch"], old["kpt_refine_top"]
    config = ModelConfig.from_dict(old)
    assert config.kpt_refine == 0 and YOLOPose(config).refiner is None


def test_top_refines_the_highest_objectness_candidates_alone() -> None:
    """``top=T``: the T candidates of each image with the highest objectness (over all
    levels) get exactly the shift that refining every candidate gives them; the others keep
    the head's keypoints."""
    torch.manual_seed(0)
    every = KeypointRefiner(in_channels=8, channels=8, num_classes=2, num_keypoints=6,
                            strides=(8.0, 16.0))
    with torch.no_grad():
        every.mlp.weight2.normal_()
    top = KeypointRefiner(in_channels=8, channels=8, num_classes=2, num_keypoints=6,
                          strides=(8.0, 16.0), top=5)
    top.load_state_dict(every.state_dict())
    raw = [torch.randn(2, 3, 8, 8, 5 + 2 + 18), torch.randn(2, 3, 4, 4, 5 + 2 + 18)]
    stride4 = torch.randn(2, 8, 16, 16)
    every.eval(), top.eval()
    with torch.no_grad():
        full, some = every(raw, stride4), top(raw, stride4)
    flat = [torch.cat([x.reshape(2, -1, 25) for x in out], dim=1) for out in (raw, full, some)]
    before, refined, chosen = flat
    picked = before[:, :, 4].topk(5, dim=1).indices
    for image in range(2):
        mask = torch.zeros(before.shape[1], dtype=torch.bool)
        mask[picked[image]] = True
        torch.testing.assert_close(chosen[image, mask], refined[image, mask])
        torch.testing.assert_close(chosen[image, ~mask], before[image, ~mask])
    assert not torch.allclose(refined[:, :, 7:], before[:, :, 7:])
