"""The report's figures, written as PNG files: precision-recall curves, the grade confusion
matrix and the keypoint deviation scatter (paper Fig 14)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.metrics.confusion import MISSED
from yolopc.metrics.detection import RECALL_THRESHOLDS
from yolopc.report.collect import ModelRun


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rgb(colour: str) -> tuple[float, float, float]:
    red, green, blue = schema.COLOURS_RGB[colour]
    return red / 255, green / 255, blue / 255


def precision_recall_figure(runs: list[ModelRun], path: Path) -> Path:
    """Box (IoU 0.5) and pose (OKS 0.5) precision against recall, one panel per task and grade,
    one line per model (the area under a line is that AP50)."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, schema.NUM_CLASSES, figsize=(5 * schema.NUM_CLASSES, 8),
                                squeeze=False)
    for row, task in enumerate(("box", "pose")):
        for col, grade in enumerate(schema.CLASS_NAMES):
            axis = axes[row][col]
            for run in runs:
                curve = run.curves.get(grade, {}).get(task) or []
                if curve:
                    ap = float(np.mean(curve))
                    axis.plot(RECALL_THRESHOLDS, curve, label=f"{run.name} (AP50 {ap:.3f})")
            axis.set(title=f"{grade} {task}", xlabel="recall", ylabel="precision",
                     xlim=(0, 1), ylim=(0, 1.02))
            axis.grid(alpha=0.3)
            axis.legend(loc="lower left", fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def confusion_figure(runs: list[ModelRun], path: Path) -> Path:
    """Per model, true grade (rows) x detected grade or missed (columns) at its operating
    confidence, with the false positives per grade as a last row."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.8), squeeze=False)
    columns = [*schema.CLASS_NAMES, MISSED]
    rows = [*schema.CLASS_NAMES, "false positive"]
    for axis, run in zip(axes[0], runs):
        confusion = run.metrics["grade_confusion"]
        table = np.zeros((len(rows), len(columns)), int)
        for r, truth in enumerate(schema.CLASS_NAMES):
            table[r] = [confusion["matrix"][truth][c] for c in columns]
        table[-1, :-1] = [confusion["false_positives"][g] for g in schema.CLASS_NAMES]
        axis.imshow(table, cmap="Blues")
        for (r, c), value in np.ndenumerate(table):
            if r == len(rows) - 1 and c == len(columns) - 1:
                continue
            axis.text(c, r, str(value), ha="center", va="center",
                      color="white" if value > table.max() / 2 else "black")
        axis.set_xticks(range(len(columns)), [f"as {c}" for c in columns])
        axis.set_yticks(range(len(rows)), rows)
        axis.set_title(f"{run.name}\nconf {confusion['conf']:.2f}, "
                       f"double-graded {confusion['double_graded']}", fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def keypoint_deviations(run: ModelRun) -> dict[str, dict[str, np.ndarray]]:
    """Keypoint name -> ``{"px": (N, 2), "norm": (N, 2)}``: predicted minus true position of the
    keypoint of every matched shoot (at the operating confidence) that labels it and whose
    detected grade owns it, in pixels and over sqrt(w * h) of the true box."""
    found: dict[str, dict[str, list]] = {n: {"px": [], "norm": []} for n in schema.KEYPOINT_NAMES}
    for record, pairs in zip(run.images, run.pairs()):
        for g, d in zip(pairs.gt, pairs.det):
            truth, pred = record.gt.keypoints[g], record.pred.keypoints[d]
            x1, y1, x2, y2 = record.gt.boxes[g]
            size = float(np.sqrt(max((x2 - x1) * (y2 - y1), 1e-9)))
            owned = np.asarray(schema.CLASS_KEYPOINT_MASK[int(record.gt.classes[g])]) & \
                np.asarray(schema.CLASS_KEYPOINT_MASK[int(record.pred.classes[d])])
            for slot, name in enumerate(schema.KEYPOINT_NAMES):
                if owned[slot] and truth[slot, 2] != schema.ABSENT:
                    delta = pred[slot, :2] - truth[slot, :2]
                    found[name]["px"].append(delta)
                    found[name]["norm"].append(delta / size)
    return {name: {unit: np.asarray(values, float).reshape(-1, 2)
                   for unit, values in units.items()} for name, units in found.items()}


def deviation_summary(deviations: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Per keypoint: count, mean offset and mean distance, normalised and in pixels."""
    summary = {}
    for name, units in deviations.items():
        entry: dict[str, Any] = {"count": int(len(units["px"]))}
        for unit, values in units.items():
            if len(values):
                entry[f"mean_{unit}"] = [float(v) for v in values.mean(axis=0)]
                entry[f"distance_{unit}"] = float(np.linalg.norm(values, axis=1).mean())
        summary[name] = entry
    return summary


def deviation_figure(runs: list[ModelRun], path: Path, limit: float = 0.5) -> Path:
    """Paper Fig 14: one column per model, normalised deviations (top) and pixels (bottom), one
    colour per keypoint, each keypoint's mean offset marked with a cross; every model on the same
    scales (``limit`` normalised, the 98th percentile of every pixel offset)."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, len(runs), figsize=(4.6 * len(runs), 9), squeeze=False)
    every = [keypoint_deviations(run) for run in runs]
    pixels = np.concatenate([d["px"] for deviations in every for d in deviations.values()]
                            + [np.zeros((0, 2))])
    reach = max(float(np.percentile(np.abs(pixels), 98)) if len(pixels) else 1.0, 1.0)
    for col, (run, deviations) in enumerate(zip(runs, every)):
        for row, (unit, span) in enumerate((("norm", limit), ("px", reach))):
            axis = axes[row][col]
            for name, values in deviations.items():
                points = values[unit]
                if not len(points):
                    continue
                colour = _rgb(schema.KEYPOINT_COLOURS[name])
                axis.scatter(points[:, 0], points[:, 1], s=6, alpha=0.45, color=colour,
                             label=name)
                mean = points.mean(axis=0)
                axis.scatter([mean[0]], [mean[1]], s=90, marker="X", color=colour,
                             edgecolors="black", linewidths=0.8)
            axis.axhline(0, color="grey", lw=0.6)
            axis.axvline(0, color="grey", lw=0.6)
            axis.set(xlim=(-span, span), ylim=(span, -span), aspect="equal",
                     xlabel="x error" + (" / sqrt(w h)" if unit == "norm" else " (px)"),
                     ylabel="y error" + (" / sqrt(w h)" if unit == "norm" else " (px)"))
            axis.set_title(f"{run.name}: {'normalised' if unit == 'norm' else 'pixels'}",
                           fontsize=9)
            axis.grid(alpha=0.3)
        if any(len(values["norm"]) for values in deviations.values()):
            axes[0][col].legend(fontsize=7, loc="upper right", markerscale=2)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
