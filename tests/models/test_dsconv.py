"""Dynamic Snake Convolution: learning offsets, kernel geometry, shapes, export."""

from __future__ import annotations

import copy
from functools import partial

import pytest
import torch
import torch.nn.functional as F

from yolopc.models.common import fuse_modules
from yolopc.models.dsconv import DSConv, SnakeConv, accumulate_offsets, snake_sample

K = 9
C = K // 2


def _weighted_loss(out: torch.Tensor) -> torch.Tensor:
    """A loss whose gradient survives training-mode BatchNorm (unlike ``out.sum()``)."""
    return (out * torch.randn_like(out)).sum()


def _zero_offsets(snake: SnakeConv) -> None:
    """Make the offset branch output 0 whatever the input."""
    torch.nn.init.zeros_(snake.offset.conv.weight)
    torch.nn.init.zeros_(snake.offset.bn.weight)
    torch.nn.init.zeros_(snake.offset.bn.bias)


def _bend(snake: SnakeConv) -> None:
    """Give the offset branch (zero-started, a straight kernel) steps all over (-1, 1)."""
    torch.nn.init.normal_(snake.offset.conv.weight, std=0.5)
    torch.nn.init.ones_(snake.offset.bn.weight)


def _point(sampled: torch.Tensor, k: int) -> torch.Tensor:
    """Samples of kernel point k from ``snake_sample``'s ``(B, H, W, K, C)`` as ``(B, C, H, W)``."""
    return sampled[:, :, :, k].permute(0, 3, 1, 2)


def _grid_sample_snake(snake: SnakeConv, x: torch.Tensor) -> torch.Tensor:
    """``snake(x)`` computed as in the DSConv authors' code, independently of ``snake_sample``.

    ``grid_sample`` reads the K points of every pixel into K columns ("x") or K rows ("y") per
    pixel, and ``snake.conv``'s (1, K) or (K, 1) convolution with stride K weighs them.
    """
    offsets = torch.tanh(snake.offset(x))
    b, _, h, w = x.shape
    k = offsets.shape[1] // 2
    steps = offsets[:, :k] if snake.morph == "x" else offsets[:, k:]
    along = (torch.arange(k, dtype=x.dtype) - k // 2).view(1, k, 1, 1)
    rows = torch.arange(h, dtype=x.dtype).view(1, 1, h, 1)
    cols = torch.arange(w, dtype=x.dtype).view(1, 1, 1, w)
    across = snake.extend_scope * accumulate_offsets(steps)
    if snake.morph == "x":
        px, py = (cols + along).expand_as(steps), rows + across
    else:
        px, py = cols + across, (rows + along).expand_as(steps)
    grid = torch.stack(((2 * px + 1) / w - 1, (2 * py + 1) / h - 1), dim=-1)  # (B, K, H, W, 2)
    if snake.morph == "x":
        grid = grid.permute(0, 2, 3, 1, 4).reshape(b, h, w * k, 2)
    else:
        grid = grid.permute(0, 2, 1, 3, 4).reshape(b, h * k, w, 2)
    sampled = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return snake.conv(sampled)


def _shift(x: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
    """``out[..., i, j] = x[..., i + dy, j + dx]``, zeros outside the image."""
    h, w = x.shape[-2:]
    out = torch.zeros_like(x)
    out[..., max(0, -dy) : min(h, h - dy), max(0, -dx) : min(w, w - dx)] = x[
        ..., max(0, dy) : min(h, h + dy), max(0, dx) : min(w, w + dx)
    ]
    return out


@pytest.mark.parametrize("morph", ["x", "y"])
@pytest.mark.parametrize(("kernel_size", "extend_scope"), [(9, 1.0), (5, 2.5), (3, 6.0)])
@pytest.mark.parametrize("training", [False, True])
def test_snake_conv_matches_grid_sample_reference(
    morph: str, kernel_size: int, extend_scope: float, training: bool
) -> None:
    torch.manual_seed(0)
    snake = SnakeConv(5, 6, kernel_size, morph, extend_scope)
    snake(torch.randn(3, 5, 9, 11))  # non-trivial BatchNorm statistics
    _bend(snake)
    snake.train(training)
    reference = copy.deepcopy(snake)
    x = torch.randn(2, 5, 9, 11)
    torch.testing.assert_close(snake(x), _grid_sample_snake(reference, x), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("morph", ["x", "y"])
def test_snake_conv_gradients_match_grid_sample_reference(morph: str) -> None:
    """In float64 the two formulations agree to rounding, in every gradient."""
    torch.manual_seed(0)
    snake = SnakeConv(4, 5, K, morph, extend_scope=1.5).double()
    _bend(snake)
    reference = copy.deepcopy(snake)
    x = torch.randn(2, 4, 8, 10, dtype=torch.float64)
    grad = torch.randn(2, 5, 8, 10, dtype=torch.float64)
    ours, theirs = x.clone().requires_grad_(), x.clone().requires_grad_()
    snake(ours).backward(grad)
    _grid_sample_snake(reference, theirs).backward(grad)
    torch.testing.assert_close(ours.grad, theirs.grad, atol=1e-10, rtol=1e-10)
    for (name, p), q in zip(snake.named_parameters(), reference.parameters()):
        torch.testing.assert_close(p.grad, q.grad, atol=1e-10, rtol=1e-10, msg=name)


@pytest.mark.parametrize("morph", ["x", "y"])
def test_a_new_snake_starts_straight_and_sends_no_gradient_through_its_offsets(morph: str):
    torch.manual_seed(0)
    snake = SnakeConv(3, 4, K, morph)
    x = torch.randn(2, 3, 11, 12, requires_grad=True)
    assert torch.equal(snake.steps(x), torch.zeros(2, K, 11, 12))
    _weighted_loss(snake(x)).backward()
    assert not torch.any(snake.offset.conv.weight.grad)  # the offset path is closed ...
    used = slice(0, K) if morph == "x" else slice(K, 2 * K)
    scale_grad = snake.offset.bn.weight.grad[used]
    assert (scale_grad[torch.arange(K) != C] != 0).all()  # ... but its scale learns to open it


@pytest.mark.parametrize("morph", ["x", "y"])
def test_snake_offset_conv_learns(morph: str) -> None:
    torch.manual_seed(0)
    snake = SnakeConv(3, 4, K, morph)
    torch.nn.init.ones_(snake.offset.bn.weight)  # as after some training
    _weighted_loss(snake(torch.randn(2, 3, 11, 12))).backward()
    grad = snake.offset.conv.weight.grad
    assert grad is not None, "the offsets are cut from the graph"
    used = grad[:K] if morph == "x" else grad[K:]
    per_point = used.abs().sum(dim=(1, 2, 3))
    assert (per_point[torch.arange(K) != C] > 0).all()  # every off-centre step is learned
    assert per_point[C] == 0  # the centre point never moves


def test_dsconv_offset_convs_learn() -> None:
    torch.manual_seed(0)
    m = DSConv(3, 4)
    for snake in (m.snake_x, m.snake_y):
        torch.nn.init.ones_(snake.offset.bn.weight)
    _weighted_loss(m(torch.randn(2, 3, 10, 9))).backward()
    assert m.snake_x.offset.conv.weight.grad[:K].abs().sum() > 0
    assert m.snake_y.offset.conv.weight.grad[K:].abs().sum() > 0


def test_sampling_gradients_match_finite_differences() -> None:
    """Gradients w.r.t. the steps and the input, including points that leave the image."""
    torch.manual_seed(0)
    x = torch.randn(2, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    steps = (0.8 * torch.rand(2, K, 5, 6, dtype=torch.float64) - 0.4).requires_grad_()
    for morph in ("x", "y"):
        sample = partial(snake_sample, morph=morph, extend_scope=0.7)
        assert torch.autograd.gradcheck(sample, (x, steps))


@pytest.mark.parametrize("morph", ["x", "y"])
def test_zero_offsets_equal_straight_line_conv(morph: str) -> None:
    torch.manual_seed(0)
    snake = SnakeConv(3, 5, K, morph)
    _zero_offsets(snake)
    snake.train()
    snake(torch.randn(4, 3, 9, 10))  # non-trivial BatchNorm statistics
    snake.eval()
    x = torch.randn(2, 3, 9, 10)
    padding = (0, C) if morph == "x" else (C, 0)  # 1x9 along x, 9x1 along y
    line = F.conv2d(x, snake.conv.conv.weight, padding=padding)
    expected = snake.conv.act(snake.conv.bn(line))
    torch.testing.assert_close(snake(x), expected, atol=1e-5, rtol=1e-5)


def test_offsets_accumulate_from_the_centre() -> None:
    steps = torch.arange(1.0, K + 1).view(1, K, 1, 1)
    acc = accumulate_offsets(steps).flatten()
    assert acc[C] == 0
    for d in range(1, C + 1):
        assert acc[C + d] == steps.flatten()[C + 1 : C + d + 1].sum()
        assert acc[C - d] == steps.flatten()[C - d : C].sum()


@pytest.mark.parametrize("morph", ["x", "y"])
def test_unit_steps_move_point_by_its_distance(morph: str) -> None:
    """Steps of +1 pixel bend the line into a V: point c +/- d sits d pixels across it."""
    torch.manual_seed(0)
    x = torch.randn(2, 3, 8, 11)
    steps = torch.ones(2, K, 8, 11)
    sampled = snake_sample(x, steps, morph)
    for k in range(K):
        d = k - C
        expected = _shift(x, dy=abs(d), dx=d) if morph == "x" else _shift(x, dy=d, dx=abs(d))
        torch.testing.assert_close(_point(sampled, k), expected)


def test_half_pixel_offsets_interpolate_bilinearly() -> None:
    torch.manual_seed(0)
    x = torch.randn(1, 2, 7, 9)
    steps = torch.ones(1, K, 7, 9)
    sampled = snake_sample(x, steps, "x", extend_scope=0.5)
    # point c + 1 is half a pixel down: the mean of rows i and i + 1 at column j + 1
    expected = 0.5 * (_shift(x, 0, 1) + _shift(x, 1, 1))
    torch.testing.assert_close(_point(sampled, C + 1), expected)


@pytest.mark.parametrize(("h", "w"), [(1, 1), (7, 13), (16, 5)])
def test_output_shapes(h: int, w: int) -> None:
    x = torch.randn(3, 4, h, w)
    for morph in ("x", "y"):
        assert SnakeConv(4, 6, K, morph)(x).shape == (3, 6, h, w)
        assert SnakeConv(4, 6, 5, morph)(x).shape == (3, 6, h, w)
    assert DSConv(4, 6)(x).shape == (3, 6, h, w)
    for morph in ("x", "y"):
        assert snake_sample(x, torch.zeros(3, K, h, w), morph).shape == (3, h, w, K, 4)


def test_invalid_arguments_raise() -> None:
    with pytest.raises(ValueError, match="stride"):
        DSConv(4, 4, 3, 2)
    with pytest.raises(ValueError, match="odd"):
        SnakeConv(4, 4, kernel_size=4)
    with pytest.raises(ValueError, match="morph"):
        SnakeConv(4, 4, morph="z")


def test_parameter_count_formula() -> None:
    for c1, c2, k, kk in [(8, 16, 3, 9), (5, 7, 1, 5)]:
        expected = (k * k + 2 * kk) * c1 * c2 + 3 * c2**2 + 36 * kk * c1 + 8 * kk + 8 * c2
        assert sum(p.numel() for p in DSConv(c1, c2, k, kernel_size=kk).parameters()) == expected


def test_extreme_offsets_read_zeros_with_finite_gradients() -> None:
    torch.manual_seed(0)
    m = DSConv(3, 4, extend_scope=1000.0)
    x = torch.randn(2, 3, 6, 7, requires_grad=True)
    _weighted_loss(m(x)).backward()
    grads = [x.grad] + [p.grad for p in m.parameters()]
    assert all(torch.isfinite(g).all() for g in grads)
    steps = torch.ones(1, K, 6, 7)
    sampled = snake_sample(x[:1].detach(), 1000.0 * steps, "y")
    assert (sampled[:, :, :, C] != 0).all()  # the centre never moves
    assert (sampled[:, :, :, C + 1 :] == 0).all()


def test_bfloat16_follows_float32() -> None:
    torch.manual_seed(0)
    m = DSConv(4, 8).eval()
    x = torch.randn(2, 4, 9, 10)
    out = m.to(torch.bfloat16)(x.to(torch.bfloat16))
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), m.float()(x), atol=0.1, rtol=0.05)


def test_fused_dsconv_matches_unfused() -> None:
    torch.manual_seed(0)
    m = DSConv(4, 8)
    m(torch.randn(4, 4, 9, 10))  # non-trivial BatchNorm statistics
    m.eval()
    x = torch.randn(2, 4, 9, 10)
    expected = m(x)
    torch.testing.assert_close(fuse_modules(m)(x), expected, atol=1e-5, rtol=1e-4)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the TorchScript exporter
def test_onnx_export_matches_torch(tmp_path) -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    m = DSConv(4, 8, extend_scope=3.0).eval()  # many points leave the image
    path = tmp_path / "dsconv.onnx"
    torch.onnx.export(
        m, (torch.randn(1, 4, 13, 17),), str(path), opset_version=17, dynamo=False,
        input_names=["x"], output_names=["y"], dynamic_axes={"x": {0: "b", 2: "h", 3: "w"}},
    )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for shape in [(1, 4, 13, 17), (2, 4, 6, 21), (1, 4, 30, 9)]:
        x = torch.randn(shape)
        (y,) = session.run(None, {"x": x.numpy()})
        torch.testing.assert_close(torch.from_numpy(y), m(x).detach(), atol=1e-4, rtol=1e-4)
