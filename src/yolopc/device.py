"""Which torch device a ``--device`` string names."""

from __future__ import annotations

import os

import torch


def select_device(device: str) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:1``, or GPU indices (``0``, ``0,1``: under torchrun each rank
    takes its local GPU, ``LOCAL_RANK``). A GPU on a machine without CUDA is a ``ValueError``."""
    device = str(device).strip().lower()
    if device == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine; use cpu")
    if device.startswith("cuda"):
        return torch.device(device)
    indices = [int(i) for i in device.split(",") if i.strip()]
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    return torch.device("cuda", indices[local_rank % len(indices)])
