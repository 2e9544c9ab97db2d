"""What a training run writes besides its weights: ``results.csv``, ``results.png`` and the
line printed after each epoch."""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

from yolopc.viz.plots import plot_results

PLOT_EVERY_S = 30.0
PLOT_SHARE = 0.02
"""During training results.png is redrawn at most every ``PLOT_EVERY_S`` seconds, and so that
drawing takes at most ``PLOT_SHARE`` of the time: a plot costs 1-3 s on a small CPU, 7% of a
5-minute demo's epochs when redrawn after each of them."""


def plot_due(since_last_s: float, plot_cost_s: float) -> bool:
    """Whether results.png is redrawn now, ``since_last_s`` after the last drawing, which
    took ``plot_cost_s``."""
    return since_last_s > max(PLOT_EVERY_S, plot_cost_s / PLOT_SHARE)


def column(name: str) -> str:
    """results.csv column of a training statistic: losses under ``train/``, gradient norms
    (``grad/``) and assignment statistics (``pos/``) as they are."""
    return name if name.startswith(("grad/", "pos/")) else f"train/{name}"


def metric_columns(metrics: dict[str, Any]) -> dict[str, float]:
    """results.csv columns of the val metrics: every number, and every mapping of numbers
    one level down as ``key/name`` (``nme_per_keypoint/bud_top``, ``picking_point_px/median``);
    per-class and breakdown tables stay in ``metrics.json``."""
    columns = {}
    for key, value in metrics.items():
        if isinstance(value, (int, float)):
            columns[key] = round(float(value), 5)
        elif isinstance(value, dict) and value and all(
                isinstance(v, (int, float)) for v in value.values()):
            columns.update({f"{key}/{name}": round(float(v), 5) for name, v in value.items()})
    return columns


def write_results(path: Path, row: dict[str, Any]) -> None:
    """Append ``row`` to results.csv under its header; a row with new columns rewrites the
    file with the wider header (earlier rows get empty cells there)."""
    rows: list[dict[str, Any]] = []
    header = list(row)
    if path.exists():
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            rows = list(reader)
            header = list(reader.fieldnames or [])
    if not path.exists() or not set(row) <= set(header):
        header += [key for key in row if key not in header]
        with path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=header)
            writer.writeheader()
            writer.writerows(rows + [row])
        return
    with path.open("a", newline="") as handle:
        csv.DictWriter(handle, fieldnames=header).writerow(row)


def epoch_line(row: dict[str, Any]) -> str:
    """The line printed after an epoch: its loss, main metrics, fitness and seconds."""
    shown = ("epoch", "train/loss", "box_AP50", "pose_AP50", "APK", "NME", "fitness", "seconds")
    return "  ".join(f"{k} {row[k]:.4g}" if isinstance(row[k], float) else f"{k} {row[k]}"
                     for k in shown if k in row)


class RunLog:
    """results.csv (a row per epoch) and results.png (redrawn as :func:`plot_due` allows, and
    at the end) of the run folder ``run_dir``."""

    def __init__(self, run_dir: Path) -> None:
        self.csv, self.png = run_dir / "results.csv", run_dir / "results.png"
        self.last_plot, self.plot_cost = time.time(), 0.0

    def add(self, epoch: int, losses: dict[str, float], metrics: dict[str, Any], lr: float,
            fitness: float, seconds: float) -> str:
        """Write an epoch's row (losses under ``train/``, the val metrics, the learning rate of
        the first parameter group, fitness, seconds); returns its :func:`epoch_line`."""
        row = {"epoch": epoch, **{column(k): round(v, 5) for k, v in losses.items()},
               **metric_columns(metrics), "lr": lr, "fitness": round(fitness, 5),
               "seconds": round(seconds, 1)}
        write_results(self.csv, row)
        if plot_due(time.time() - self.last_plot, self.plot_cost):
            started = time.time()
            plot_results(self.csv, self.png)
            self.last_plot = time.time()
            self.plot_cost = self.last_plot - started
        return epoch_line(row)

    def close(self) -> None:
        plot_results(self.csv, self.png)
