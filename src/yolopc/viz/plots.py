"""Plots of a training run: losses and metrics per epoch from ``results.csv``."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)

METRICS = ("box_AP50", "box_AP50_95", "pose_AP50", "pose_AP50_95", "APK", "NME")


def _value(text: str | None) -> float:
    """A results.csv cell as a number; empty cells and -1 (no matched shoot yet) are gaps."""
    if text in (None, ""):
        return math.nan
    value = float(text)
    return math.nan if value == -1 else value


def panel_title(column: str) -> str:
    """``train/box`` -> ``box loss``, ``train/loss`` -> ``loss``, ``grad/total`` ->
    ``gradient norm``, metrics as they are."""
    if column == "grad/total":
        return "gradient norm (before clipping)"
    name = column.removeprefix("train/")
    return name if not column.startswith("train/") or name == "loss" else f"{name} loss"


def plot_results(csv_path: Path, out_path: Path) -> Path | None:
    """One panel per training loss, per metric and for the gradient norm against the epoch;
    returns ``out_path``. Missing values (and the -1 of APK and NME before any shoot is
    matched) are drawn as gaps."""
    with Path(csv_path).open() as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return None
    epochs = [int(r["epoch"]) for r in rows]
    columns = [c for c in rows[0] if c.startswith("train/") and c != "train/skipped_batches"]
    columns += [c for c in METRICS if c in rows[0]]
    columns += [c for c in ("grad/total",) if c in rows[0]]
    cols = min(len(columns), 4) or 1
    lines = (len(columns) + cols - 1) // cols or 1
    figure, axes = plt.subplots(lines, cols, figsize=(3.2 * cols, 2.6 * lines), squeeze=False)
    for axis, column in zip(axes.flat, columns):
        values = [_value(r.get(column)) for r in rows]
        axis.plot(epochs, values, marker="o", markersize=3)
        if column.startswith("grad/") and any(v > 0 for v in values):
            axis.set_yscale("log")
        axis.set_title(panel_title(column), fontsize=9)
        axis.set_xlabel("epoch", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    for axis in list(axes.flat)[len(columns):]:
        axis.axis("off")
    figure.tight_layout()
    figure.savefig(out_path, dpi=100)
    plt.close(figure)
    return Path(out_path)
