"""Shared pieces of the benchmarks (not benchmarks themselves): where results and working
folders go, and Ultralytics as an offline peer (``helpers.peers``)."""

import platform
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
"""Where every benchmark writes its JSON (and figures) by default: the evidence the docs cite."""
WORK = Path(__file__).resolve().parents[1] / "work"
"""Scratch folders of the benchmarks that train (datasets, runs): ignored by git."""


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), to print beside every timing."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def package_version(package: str) -> str | None:
    """The installed version of ``package``, or None (the peers extra is optional)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None


def our_model(name: str):
    """``PRESET`` or ``PRESET+KEY=VALUE+...`` (e.g. ``yolo-pc-n+kpt_refine=32``): a new
    ``YOLOPose`` of the preset with those ``ModelConfig`` fields changed (values read as YAML)."""
    import yaml

    from yolopc.models.yolo_pose import ModelConfig, YOLOPose, preset

    base, *changes = name.split("+")
    fields = {key: yaml.safe_load(value) for key, value in (c.split("=", 1) for c in changes)}
    return YOLOPose(ModelConfig.from_dict({**preset(base).to_dict(), **fields}))
