"""Precise BatchNorm statistics: exact averages over a few cached training batches."""

from __future__ import annotations

import torch
from torch import nn

from yolopc.engine.precise_bn import cached_batches, recompute_bn_statistics


def test_statistics_become_the_average_over_the_batches_and_weights_stay():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4, momentum=0.03))
    model.eval()
    batches = [torch.randn(2, 3, 5, 5) * (i + 1) + i for i in range(3)]
    weights = model[0].weight.clone()
    assert recompute_bn_statistics(model, iter(batches), max_batches=2) == 2
    with torch.no_grad():
        outs = [model[0](b) for b in batches[:2]]
    means = torch.stack([o.mean(dim=(0, 2, 3)) for o in outs])
    variances = torch.stack([o.var(dim=(0, 2, 3), unbiased=True) for o in outs])
    torch.testing.assert_close(model[1].running_mean, means.mean(0))
    torch.testing.assert_close(model[1].running_var, variances.mean(0))
    assert torch.equal(model[0].weight, weights) and not model.training
    assert model[1].momentum == 0.03


def test_cached_batches_are_exact_uint8_copies_of_loader_images():
    images = [torch.randint(0, 256, (2, 3, 4, 4)).float() / 255 for _ in range(5)]
    cached = cached_batches(({"images": x} for x in images), 3)
    assert len(cached) == 3 and all(b.dtype == torch.uint8 for b in cached)
    for original, kept in zip(images, cached):
        assert torch.equal(kept.float() / 255, original)


def test_cached_batches_read_no_batch_beyond_those_kept():
    read = []

    def loader():
        for i in range(5):
            read.append(i)
            yield {"images": torch.zeros(1, 3, 2, 2)}

    assert len(cached_batches(loader(), 3)) == 3 and read == [0, 1, 2]
    assert cached_batches(loader(), 0) == [] and read == [0, 1, 2]
