"""Multi-GPU and multi-node training through ``torchrun`` (DistributedDataParallel).

``torchrun --nproc_per_node N -m yolopc.cli train ...`` sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK``; :func:`setup` then joins the process group (NCCL on GPUs, gloo on CPUs).
Only rank 0 evaluates and writes files; the others train and wait at barriers. Without those
variables every function here is a no-op, so single-process training takes the same code path.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as torch_dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler


def world_size() -> int:
    return int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    return int(os.environ.get("RANK", "0"))


def local_rank() -> int:
    return int(os.environ.get("LOCAL_RANK", "0"))


def is_distributed() -> bool:
    return world_size() > 1


def is_main_process() -> bool:
    return rank() == 0


def setup() -> None:
    """Join the process group once, when launched by torchrun."""
    if is_distributed() and not torch_dist.is_initialized():
        if torch.cuda.is_available():
            torch.cuda.set_device(local_rank())
            # gloo beside NCCL carries the small CPU tensors of the broadcasts below
            torch_dist.init_process_group("cpu:gloo,cuda:nccl")
        else:
            torch_dist.init_process_group("gloo")


def cleanup() -> None:
    if torch_dist.is_initialized():
        torch_dist.destroy_process_group()


def barrier() -> None:
    if torch_dist.is_initialized():
        torch_dist.barrier()


def broadcast_flag(flag: bool) -> bool:
    """Rank 0's ``flag`` on every rank (e.g. "stop training")."""
    return bool(broadcast_int(int(flag)))


def broadcast_int(value: int) -> int:
    """Rank 0's ``value`` on every rank (e.g. the epoch count a time limit allows)."""
    if not torch_dist.is_initialized():
        return value
    tensor = torch.tensor([int(value)])
    torch_dist.broadcast(tensor, src=0)
    return int(tensor.item())


def wrap(model: nn.Module, device: torch.device) -> nn.Module:
    """The model wrapped in DDP when distributed (SyncBatchNorm across ranks), else itself."""
    if not is_distributed():
        return model
    model = nn.SyncBatchNorm.convert_sync_batchnorm(model) if device.type == "cuda" else model
    device_ids = [device.index] if device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids)


def sampler(dataset: Dataset, shuffle: bool, seed: int) -> DistributedSampler | None:
    """A DistributedSampler giving each rank its share, or None when not distributed."""
    if not is_distributed():
        return None
    return DistributedSampler(dataset, num_replicas=world_size(), rank=rank(), shuffle=shuffle,
                              seed=seed)


def set_epoch(loader: DataLoader, seed: int) -> None:
    """Reseed the loader's shuffling for an epoch: the sampler's epoch, or its generator."""
    if isinstance(loader.sampler, DistributedSampler):
        loader.sampler.set_epoch(seed)
    elif loader.generator is not None:
        loader.generator.manual_seed(seed)
