"""What ``yolopc demo`` runs (importable without torch, for the command line's defaults)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

START_WEIGHTS = "yolo-pc-n-synth"
"""The shipped weights that ``yolopc train`` and ``yolopc demo`` start from when nothing names a
network or weights: the pretrained nano (measured better than scratch at 5, 15 and 30 CPU
minutes, docs/models.md)."""


@dataclass
class DemoOptions:
    """What the demo runs. minutes: training budget; images: synthetic photos for the dataset
    (12.5% of them, at least 30 with the default 240, are the test split); size: (width,
    height) of each photo; imgsz: network input; holdout: unseen scenes to predict; weights:
    the checkpoint training starts from: the shipped ``yolo-pc-n-synth`` (measured better than
    scratch in the demo's 5 minutes: docs/models.md), a path, or None / ``none``: scratch."""

    out: Path = Path("demo")
    minutes: float = 5.0
    images: int = 240
    size: tuple[int, int] = (640, 480)
    imgsz: int = 320
    batch: int = 8
    holdout: int = 4
    difficulty: str = "normal"
    seed: int = 0
    workers: int = -1
    progress: bool = True
    weights: str | None = START_WEIGHTS
