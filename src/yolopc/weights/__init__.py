"""Weights that ship inside the package, loaded by name and never downloaded.

``--weights yolo-pc-n-synth`` (or ``YOLOPC.load("yolo-pc-n-synth")``) resolves to the file of
that name in this folder: a ``yolo-pc-n`` pretrained on a broad synthetic corpus by
``benchmarks/pretrain.py``, its weights stored in float16 (they load into a float32 network),
with the corpus recipe, the commit, the training budget and a sha256 of the weights in its
``pretrained`` entry (docs/models.md, "Starting weights").
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

FOLDER = Path(__file__).resolve().parent
NAMED_WEIGHTS: dict[str, str] = {"yolo-pc-n-synth": "yolo-pc-n-synth.pt"}
"""Name -> file in this folder."""
SCRATCH = ("none", "scratch")
"""What ``--weights`` takes to mean "no starting weights"."""


def is_named(weights: str | Path | None) -> bool:
    """True when ``weights`` is one of ``NAMED_WEIGHTS`` (not a path that happens to exist)."""
    return weights is not None and str(weights) in NAMED_WEIGHTS and not Path(weights).exists()


def resolve_weights(weights: str | Path) -> Path:
    """The file of a named weight (``NAMED_WEIGHTS``), or ``weights`` itself as a path.

    Raises ``FileNotFoundError`` naming the weights when a named file is not in this install."""
    if not is_named(weights):
        return Path(weights)
    path = FOLDER / NAMED_WEIGHTS[str(weights)]
    if not path.is_file():
        raise FileNotFoundError(f"{weights}: the named weights are not in this install "
                                f"(expected {path}); reinstall yolopc, or give a checkpoint path")
    return path


def state_sha256(state: dict[str, torch.Tensor]) -> str:
    """sha256 over a state dict's names, dtypes, shapes and bytes, in key order."""
    digest = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def half_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Floating tensors in float16 (half the bytes), integer ones (BatchNorm's step) as they
    are."""
    return {k: v.detach().cpu().half() if v.is_floating_point() else v.detach().cpu()
            for k, v in state.items()}
