"""The training-time BatchNorm + SiLU: the same numbers as the modules, less kept for backward."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from yolopc.models import bn_silu, common
from yolopc.models.common import Conv
from yolopc.models.yolo_pose import YOLOPose, preset


def saved_bytes(run) -> int:
    """Bytes of the distinct storages that autograd keeps while ``run()`` builds its graph."""
    storages: dict[int, int] = {}

    def pack(tensor: torch.Tensor) -> torch.Tensor:
        storage = tensor.untyped_storage()
        storages[storage.data_ptr()] = storage.nbytes()
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        run()
    return sum(storages.values())


def plain(block: Conv, x: torch.Tensor) -> torch.Tensor:
    """The block as nn modules run it, one after the other."""
    return block.act(block.bn(block.conv(x)))


@pytest.mark.parametrize("memory_format", [torch.contiguous_format, torch.channels_last])
@pytest.mark.parametrize("momentum", [0.03, None])
def test_output_gradients_and_running_stats_match_the_modules(memory_format, momentum):
    torch.manual_seed(0)
    block = Conv(5, 7, 3).train()
    block.bn.momentum = momentum
    with torch.no_grad():  # a BatchNorm that is not the identity at the start
        block.bn.weight.uniform_(0.5, 2.0)
        block.bn.bias.uniform_(-1.0, 1.0)
    reference = copy.deepcopy(block)
    x = (torch.randn(4, 5, 9, 11) * 3 + 1).contiguous(memory_format=memory_format)
    x_fused, x_plain = x.clone().requires_grad_(), x.clone().requires_grad_()
    upstream = torch.randn(4, 7, 9, 11)

    for _ in range(2):  # twice: the running statistics are updated from the first call on
        fused_out, plain_out = block(x_fused), plain(reference, x_plain)
    torch.testing.assert_close(fused_out, plain_out, rtol=1e-5, atol=1e-6)
    (fused_out * upstream).sum().backward()
    (plain_out * upstream).sum().backward()

    torch.testing.assert_close(x_fused.grad, x_plain.grad, rtol=1e-4, atol=1e-5)
    for name in ("conv.weight", "bn.weight", "bn.bias"):
        fused_grad = block.get_parameter(name).grad
        torch.testing.assert_close(fused_grad, reference.get_parameter(name).grad,
                                   rtol=1e-4, atol=1e-5, msg=name)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(block.bn, name), getattr(reference.bn, name),
                                   rtol=1e-6, atol=1e-7, msg=name)
    assert int(block.bn.num_batches_tracked) == 2


def test_keeps_one_activation_less_per_block():
    block = Conv(8, 16, 3).train()
    x = torch.randn(2, 8, 32, 32, requires_grad=True)
    activation = 2 * 16 * 32 * 32 * 4  # one (2, 16, 32, 32) float32 tensor
    fused = saved_bytes(lambda: block(x))
    modules = saved_bytes(lambda: plain(block, x))
    assert modules - fused >= activation


def test_the_modules_run_where_the_fused_step_does_not_apply():
    block = Conv(4, 4, 3).eval()
    x = torch.randn(2, 4, 8, 8)
    assert not bn_silu.can_fuse(block.bn, block.act, x.requires_grad_())  # eval mode
    block.train()
    assert bn_silu.can_fuse(block.bn, block.act, x)
    with torch.no_grad():
        assert not bn_silu.can_fuse(block.bn, block.act, x)
    assert not bn_silu.can_fuse(block.bn, nn.Identity(), x)
    assert not bn_silu.can_fuse(nn.SyncBatchNorm(4).train(), block.act, x)
    assert not bn_silu.can_fuse(block.bn, block.act, x.double())
    with pytest.raises(ValueError, match="more than 1 value per channel"):
        block(torch.randn(1, 4, 1, 1))  # BatchNorm's own message, not a silent NaN


def test_the_nano_learns_the_same_gradients(monkeypatch):
    torch.manual_seed(0)
    model = YOLOPose(preset("yolo-pc-n")).train()
    reference = copy.deepcopy(model)
    images = torch.rand(2, 3, 128, 128)

    def loss_of(net: nn.Module) -> torch.Tensor:
        return sum((out.float() ** 2).mean() for out in net(images))

    loss_of(model).backward()
    with monkeypatch.context() as patch:
        patch.setattr(common, "can_fuse", lambda *args: False)  # the modules, one by one
        loss_of(reference).backward()
    worst = 0.0
    for (name, param), other in zip(model.named_parameters(), reference.parameters()):
        if param.grad is None:
            assert other.grad is None, name
            continue
        scale = other.grad.abs().max().clamp(min=1e-6)
        worst = max(worst, float((param.grad - other.grad).abs().max() / scale))
    assert worst < 1e-3
    for buffer, other in zip(model.buffers(), reference.buffers()):
        torch.testing.assert_close(buffer, other, rtol=1e-5, atol=1e-6)
