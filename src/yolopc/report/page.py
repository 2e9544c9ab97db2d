"""The report page: one self-contained HTML file (its images beside it) and its JSON twin.

Tables follow the paper: Table 4's columns per model, Table 5's lighting bins and Table 6's
occlusion levels per grade; then the precision-recall curves, the grade confusion and the
keypoint deviation scatter (Fig 14).
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

from yolopc import schema
from yolopc.report import failures as fail
from yolopc.report.collect import ModelRun
from yolopc.report.figures import (
    confusion_figure,
    deviation_figure,
    deviation_summary,
    keypoint_deviations,
    precision_recall_figure,
)

STYLE = """body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:0.6em 0 1.4em}td,th{border:1px solid #bbb;padding:3px 8px;
text-align:right}th{background:#eee}td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #ddd}p.rule{color:#555;font-size:0.9em}
p.warn{color:#b00;font-weight:bold}"""
CHECK_IMAGES = """window.addEventListener("load", () => {
  const bad = [...document.images].filter(i => !i.complete || i.naturalWidth === 0);
  document.body.dataset.missingImages = bad.length;
  if (bad.length) {
    const note = document.createElement("p");
    note.className = "warn";
    note.textContent = bad.length + " image(s) did not load: " +
      bad.map(i => i.getAttribute("src")).join(", ");
    document.body.prepend(note);
  }
});"""
"""Once the page has loaded, it says on itself how many of its images did not load
(``data-missing-images`` on the body, and a warning at the top when there are any)."""


def _number(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, (int, float)) and value < 0):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def model_row(run: ModelRun) -> dict[str, Any]:
    """Table 4's columns of one model."""
    per_class = run.metrics["per_class"]
    return {
        "model": run.name, "weights": run.weights,
        **{f"{grade}_box_AP50": per_class[grade]["box_AP50"] for grade in schema.CLASS_NAMES},
        "box_AP50": run.metrics["box_AP50"], "pose_AP50": run.metrics["pose_AP50"],
        "APK": run.metrics["APK"], "NME": run.metrics["NME"],
        "picking_point_px_median": run.metrics["picking_point_px"]["median"],
        "params_M": None if run.params is None else run.params / 1e6,
        "GFLOPs": run.gflops, "images_per_s": run.images_per_s,
    }


def bucket_rows(run: ModelRun, key: str) -> list[dict[str, Any]]:
    """Per bucket (lighting bin or occlusion level) and grade: instances, box AP50, pose AP50,
    APK, NME."""
    rows = []
    for bucket, metrics in run.metrics.get(key, {}).items():
        for grade, entry in metrics["per_class"].items():
            rows.append({"model": run.name, key: bucket, "grade": grade,
                         "instances": entry["instances"], "box_AP50": entry["box_AP50"],
                         "pose_AP50": entry["pose_AP50"], "APK": entry["APK"],
                         "NME": entry["NME"]})
    return rows


RULES = [
    f"missed: a shoot no detection matched; false: a detection that matched no shoot; wrong "
    f"grade: a matched shoot detected as the other grade; keypoint error: a matched shoot whose "
    f"mean keypoint error is over {fail.LARGE_ERROR:g} of sqrt(w h) of its box",
    f"near-vertical: the line from the picking point to the bud tip is shorter than "
    f"{fail.VERTICAL_SHARE:g} of the longer side of the box (the shoot points at the camera)",
    "occlusion: the annotated occlusion level is moderate or heavy (over 30% hidden)",
    f"distance / defocus: the variance of the Laplacian of the shoot's grey crop is in the "
    f"lowest {fail.BLUR_PERCENTILE}% of the split's shoots",
    f"truncation: the box touches the image border (within {fail.EDGE_PX:g} px)",
    f"tiny: sqrt(w h) of the box is in the lowest {fail.TINY_PERCENTILE}% of the split",
    "other: none of these; background: a false detection (no shoot)",
]


def failure_section(runs: list[ModelRun], out: Path) -> tuple[list[str], dict[str, Any]]:
    """The gallery's HTML and its counts per model."""
    modes = fail.shoot_modes(runs[0].images) if runs else []
    parts = ["<h2>Failures (paper Fig 17)</h2>", "<ul>" + "".join(
        f"<li>{html.escape(rule)}</li>" for rule in RULES) + "</ul>",
        "<p class=rule>Each tile: the ground truth (left) and the detections at the model's "
        "operating confidence (right); a failure shows in every mode it falls into.</p>"]
    counts = {}
    for index, run in enumerate(runs):
        found = fail.find_failures(run, modes)
        counts[run.name] = fail.failure_counts(found)
        parts += [f"<h3>{html.escape(run.name)}</h3>", _table(
            ["failure", *fail.MODES], [[kind, *counts[run.name][kind].values()]
                                       for kind in fail.KINDS])]
        for mode, image in fail.gallery_images(run, found, out, f"failures{index}").items():
            parts += [f"<h4>{html.escape(mode)}</h4>",
                      f'<img src="{image.name}" alt="{html.escape(run.name)}: {mode}">']
    return parts, counts


def example_section(runs: list[ModelRun], out: Path) -> list[str]:
    """Paper Figs 15-16: examples per lighting bin and per occlusion level."""
    parts = []
    titles = {"lighting": "Examples by lighting (paper Fig 15)",
              "occlusion": "Examples by occlusion (paper Fig 16)"}
    names = ", ".join(html.escape(run.name) for run in runs)
    for key, images in fail.example_images(runs, out).items():
        parts += [f"<h2>{titles[key]}</h2>",
                  f"<p class=rule>Each row: the ground truth, then {names}.</p>"]
        for bucket, image in images.items():
            parts += [f"<h3>{html.escape(bucket)}</h3>",
                      f'<img src="{image.name}" alt="{key} {html.escape(bucket)}">']
    return parts


def report_data(runs: list[ModelRun], split: str, data: str) -> dict[str, Any]:
    """Every number on the page but the failure counts, as JSON."""
    return {
        "data": data, "split": split, "images": len(runs[0].images) if runs else 0,
        "models": [model_row(run) for run in runs],
        "lighting": [row for run in runs for row in bucket_rows(run, "lighting")],
        "occlusion": [row for run in runs for row in bucket_rows(run, "occlusion")],
        "grade_confusion": {run.name: run.metrics["grade_confusion"] for run in runs},
        "precision_curves": {run.name: run.curves for run in runs},
        "keypoint_deviation": {run.name: deviation_summary(keypoint_deviations(run))
                               for run in runs},
        "metrics": {run.name: run.metrics for run in runs},
    }


def cam_section(runs: list[ModelRun], out: Path, cam: dict[str, Any]) -> list[str]:
    """Paper Fig 13: Grad-CAM heat of the checkpoints (``cam``: images, level, keypoint)."""
    from yolopc.report.gradcam import cam_grid

    path, names = cam_grid(runs, out, cam.get("images", 3), cam.get("level", 0),
                           cam.get("keypoint", "picking_point"))
    if path is None:
        return []
    who, keypoint = html.escape(", ".join(names)), html.escape(cam.get("keypoint",
                                                                        "picking_point"))
    return ["<h2>Grad-CAM (paper Fig 13)</h2>",
            f"<p class=rule>Each row: the network's input, then for {who} the heat of its "
            f"objectness and of its {keypoint} confidence on output level "
            f"{cam.get('level', 0)} (the neck's output conv), "
            "Grad-CAM: activations weighted by the mean gradient of the target, positive part, "
            "scaled to 0-1 per map. Exported models have no gradients and are left out.</p>",
            f'<img src="{path.name}" alt="Grad-CAM heatmaps">']


def write_report(runs: list[ModelRun], out: Path, split: str, data: str,
                 cam: dict[str, Any] | None = None) -> Path:
    """Write ``out/index.html``, its figures and ``out/report.json``; returns the page.
    ``cam``: Grad-CAM settings (``images``, ``level``, ``keypoint``); ``{"images": 0}``
    leaves the heatmaps out."""
    out.mkdir(parents=True, exist_ok=True)
    precision_recall_figure(runs, out / "precision_recall.png")
    confusion_figure(runs, out / "grade_confusion.png")
    deviation_figure(runs, out / "keypoint_deviation.png")
    numbers = report_data(runs, split, data)
    gallery, numbers["failures"] = failure_section(runs, out)
    (out / "report.json").write_text(json.dumps(numbers, indent=1))
    models = numbers["models"]
    grades = [f"{g} box AP50" for g in schema.CLASS_NAMES]
    parts = [f"<h1>yolopc report: {html.escape(data)}, {split} split "
             f"({numbers['images']} images)</h1>",
             "<h2>Models (paper Table 4)</h2>",
             _table(["model", *grades, "pose AP50", "APK", "NME", "picking point px",
                     "params (M)", "GFLOPs at 640", "images/s (whole pass, this CPU)"],
                    [[m["model"], *(_number(m[f"{g}_box_AP50"]) for g in schema.CLASS_NAMES),
                      _number(m["pose_AP50"]), _number(m["APK"], 1), _number(m["NME"]),
                      _number(m["picking_point_px_median"], 1), _number(m["params_M"], 2),
                      _number(m["GFLOPs"], 1), _number(m["images_per_s"], 1)]
                     for m in models])]
    for key, title in (("lighting", "Lighting (paper Table 5)"),
                       ("occlusion", "Occlusion (paper Table 6)")):
        parts += [f"<h2>{title}</h2>", _table(
            ["model", key, "grade", "shoots", "box AP50", "pose AP50", "APK", "NME"],
            [[r["model"], r[key], r["grade"], r["instances"], _number(r["box_AP50"]),
              _number(r["pose_AP50"]), _number(r["APK"], 1), _number(r["NME"])]
             for r in numbers[key]])]
    parts += [
        "<h2>Precision and recall</h2>",
        "<p class=rule>Interpolated precision at IoU 0.5 (boxes) and OKS 0.5 (pose) at each "
        "recall, as pycocotools computes it; the mean of a curve is its AP50.</p>",
        '<img src="precision_recall.png" alt="precision-recall curves">',
        "<h2>Grade confusion</h2>",
        "<p class=rule>Detections at each model's best-F1 confidence, matched to the shoots "
        "whatever their grade (IoU 0.5): a Bud2 detected as a Bud1 is a grading error.</p>",
        '<img src="grade_confusion.png" alt="grade confusion matrices">',
        "<h2>Keypoint deviation (paper Fig 14)</h2>",
        "<p class=rule>Predicted minus true position of each keypoint of every matched shoot, "
        "over sqrt(w h) of its true box (top) and in pixels (bottom); a cross marks each "
        "keypoint's mean offset.</p>",
        '<img src="keypoint_deviation.png" alt="keypoint deviation scatter">',
        *(cam_section(runs, out, cam or {}) if (cam or {}).get("images", 3) else []),
        *gallery,
        *example_section(runs, out),
    ]
    page = out / "index.html"
    page.write_text("<!DOCTYPE html><html><head><meta charset=utf-8><title>yolopc report"
                    f"</title><style>{STYLE}</style><script>{CHECK_IMAGES}</script></head>"
                    f"<body>{''.join(parts)}</body></html>")
    return page
