"""Fixtures shared across test folders."""

from __future__ import annotations

from pathlib import Path

import pytest

from yolopc.cli import main
from yolopc.data.synth import synthesize


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    """A converted dataset of 5 synthetic scenes (200 x 150), all in the train split."""
    root = tmp_path_factory.mktemp("synthetic_dataset")
    synthesize(root / "labelme", 5, seed=2, size=(200, 150))
    assert main(["convert", str(root / "labelme"), str(root / "ds"), "--test-count", "0",
                 "--val-ratio", "0"]) == 0
    return root / "ds"
