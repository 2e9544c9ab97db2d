"""Shared pieces of the benchmarks (not benchmarks themselves): where results and working
folders go, and Ultralytics as an offline peer (``helpers.peers``)."""

import platform
from pathlib import Path
from typing import Any

import torch

from yolopc.config import parse_overrides
from yolopc.models.yolo_pose import ModelConfig, YOLOPose, preset

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
"""Where every benchmark writes its JSON (and figures) by default: the evidence the docs cite."""
WORK = Path(__file__).resolve().parents[1] / "work"
"""Scratch folders of the benchmarks that train (datasets, runs): ignored by git."""


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``) and the vector kernels torch runs on it
    (e.g. ``AMD EPYC (torch AVX512)``), to print beside every timing and learning result:
    CPUs of one name differ in both, and the kernels change a training run's trajectory."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name} (torch {torch.backends.cpu.get_cpu_capability()})"


def package_version(package: str) -> str | None:
    """The installed version of ``package``, or None (the peers extra is optional)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None


def model_config(preset_name: str, changes: dict[str, Any]) -> ModelConfig:
    """The ``ModelConfig`` of a yolopc preset with ``changes`` to its fields (unknown keys
    refused, lists read as the tuples the config holds)."""
    return ModelConfig.from_dict({**preset(preset_name).to_dict(), **changes})


def our_model(name: str) -> YOLOPose:
    """``PRESET`` or ``PRESET+KEY=VALUE+...`` (e.g. ``yolo-pc-n+kpt_refine=32``): a new
    ``YOLOPose`` of the preset with those ``ModelConfig`` fields changed (values read as YAML)."""
    base, *changes = name.split("+")
    return YOLOPose(model_config(base, parse_overrides(changes)))
