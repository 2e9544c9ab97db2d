"""GhostConv: a cheaper drop-in for Conv with the same output shape."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from yolopc.models.common import Conv
from yolopc.models.ghost import GhostConv, conv_factory


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def ghost_params(c1: int, c2: int, k: int, g: int = 1, s: int = 2, d: int = 5) -> int:
    """The docstring's count: primary and cheap conv weights plus 2 BatchNorm values a channel."""
    ghosts = (s - 1) * (c2 // s)
    return (c2 - ghosts) * (c1 // g) * k * k + ghosts * d * d + 2 * c2


def randomise_batchnorm(module: nn.Module) -> None:
    for bn in module.modules():
        if isinstance(bn, nn.BatchNorm2d):
            bn.running_mean.uniform_(-1, 1)
            bn.running_var.uniform_(0.5, 2)
            nn.init.uniform_(bn.weight, 0.5, 1.5)
            nn.init.uniform_(bn.bias, -0.5, 0.5)


@pytest.mark.parametrize(("c2", "s", "size"), [(64, 1, 16), (64, 2, 8), (33, 1, 16), (33, 2, 8)])
def test_output_shape_matches_conv(c2: int, s: int, size: int) -> None:
    x = torch.randn(2, 16, 16, 16)
    assert GhostConv(16, c2, 3, s)(x).shape == (2, c2, size, size)
    assert Conv(16, c2, 3, s)(x).shape == (2, c2, size, size)


@pytest.mark.parametrize(
    ("c1", "c2", "k", "g", "ratio"),
    [(64, 64, 3, 1, 2), (16, 33, 1, 1, 2), (32, 48, 3, 4, 2), (8, 30, 3, 1, 4)],
)
def test_parameter_count_equals_formula(c1: int, c2: int, k: int, g: int, ratio: int) -> None:
    ghost = GhostConv(c1, c2, k, g=g, ratio=ratio)
    assert n_params(ghost) == ghost_params(c1, c2, k, g, ratio)


def test_about_half_the_parameters_of_conv_for_3x3() -> None:
    ratio = n_params(GhostConv(64, 64, 3)) / n_params(Conv(64, 64, 3))
    assert ratio == pytest.approx(19360 / 36992)
    assert 0.45 < ratio < 0.55


def test_ratio_below_channels_is_refused() -> None:
    with pytest.raises(ValueError):
        GhostConv(8, 1, 3)


@pytest.mark.parametrize(("c2", "s"), [(32, 1), (33, 2)])
def test_fuse_keeps_eval_outputs(c2: int, s: int) -> None:
    torch.manual_seed(0)
    ghost = GhostConv(16, c2, 3, s)
    randomise_batchnorm(ghost)
    ghost.eval()
    x = torch.randn(2, 16, 12, 12)
    with torch.no_grad():
        before = ghost(x)
        ghost.fuse()
        after = ghost(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in ghost.modules())
    torch.testing.assert_close(after, before, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("c2", [32, 33])
def test_gradients_reach_every_parameter(c2: int) -> None:
    torch.manual_seed(0)
    ghost = GhostConv(8, c2, 3, 2)
    y = ghost(torch.randn(2, 8, 16, 16))
    (y * torch.randn_like(y)).sum().backward()
    for name, p in ghost.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_conv_factory_switches_the_block() -> None:
    assert conv_factory(False) is Conv
    assert conv_factory(True) is GhostConv
    block = conv_factory(True)(16, 32, 3, 2, None, 1, True)
    assert block(torch.randn(1, 16, 8, 8)).shape == (1, 32, 4, 4)
    assert conv_factory(False, cheap_kernel=3) is Conv
    assert conv_factory(True, cheap_kernel=3)(16, 32, 3).cheap.conv.kernel_size == (3, 3)


@pytest.mark.parametrize("c2", [8, 9])
def test_ghosts_read_the_intrinsic_maps_without_a_copy_when_c2_is_even(c2: int) -> None:
    # the exported graph slices only where extra intrinsic maps exist (odd c2): a slice
    # makes ONNX Runtime leave its blocked layout and come back, twice per GhostConv
    onnx = pytest.importorskip("onnx")
    import io

    block = GhostConv(4, c2, 3).eval()
    x = torch.randn(1, 4, 8, 8)
    intrinsic = block.primary(x)
    expected = torch.cat((intrinsic, block.cheap(intrinsic[:, : c2 // 2])), 1)
    torch.testing.assert_close(block(x), expected)
    buffer = io.BytesIO()
    torch.onnx.export(block, (x,), buffer, opset_version=17, dynamo=False)
    ops = [node.op_type for node in onnx.load_from_string(buffer.getvalue()).graph.node]
    assert ("Slice" in ops) == (c2 % 2 == 1)
