"""The failure gallery (paper Fig 17): every failure of a model, sorted into the paper's five
modes by stated rules, and drawn with its ground truth and its prediction.

Failures, at the model's operating confidence with the pairs of :mod:`yolopc.report.collect`:
a shoot that no detection matched (``missed``), a detection that matched no shoot (``false``),
a matched shoot detected as the other grade (``wrong grade``), and a matched shoot whose mean
keypoint error is above ``LARGE_ERROR`` of its size (``keypoint error``).

The modes of a failure come from its ground-truth shoot (a false detection has none and counts
as ``background``); a shoot may fall into several:

- ``near-vertical``: the shoot points at the camera, its projected line from the picking point
  to the bud tip shorter than ``VERTICAL_SHARE`` of the longer side of its box;
- ``occlusion``: its annotated occlusion level is moderate or heavy (over 30% hidden);
- ``distance / defocus``: the variance of the Laplacian of its grey crop is in the lowest
  ``BLUR_PERCENTILE`` percent of the split's shoots;
- ``truncation``: its box touches the image border (within ``EDGE_PX``);
- ``tiny``: sqrt(w * h) of its box is in the lowest ``TINY_PERCENTILE`` percent of the split;
- ``other``: none of the above.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.imageio import read_image
from yolopc.metrics.keypoints import normalised_errors
from yolopc.report.collect import ImageRecord, ModelRun
from yolopc.viz.draw import draw_predictions, draw_shoots, make_grid

LARGE_ERROR = 0.25
VERTICAL_SHARE = 0.5
BLUR_PERCENTILE = 20
EDGE_PX = 2.0
TINY_PERCENTILE = 10
KINDS = ("missed", "false", "wrong grade", "keypoint error")
MODES = ("near-vertical", "occlusion", "distance / defocus", "truncation", "tiny", "other",
         "background")
CROP_SIDE = 180
PER_GRID = 12


@dataclass
class Failure:
    kind: str
    image: int  # index into the run's images
    gt: int | None  # index of the shoot, None for a false detection
    det: int | None  # index of the detection, None for a missed shoot
    modes: list[str] = field(default_factory=list)


def sharpness(image: np.ndarray, box: np.ndarray) -> float:
    """Variance of the Laplacian of the grey crop of ``box`` (xyxy pixels)."""
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    crop = image[max(0, y1):max(y1 + 1, y2), max(0, x1):max(x1 + 1, x2)]
    if crop.size == 0:
        return 0.0
    return float(cv2.Laplacian(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())


def _size(boxes: np.ndarray) -> np.ndarray:
    return np.sqrt(np.clip((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 0, None))


def shoot_modes(records: list[ImageRecord]) -> list[list[list[str]]]:
    """Per image, per ground-truth shoot: its modes (see the module)."""
    sizes = np.concatenate([_size(r.gt.boxes) for r in records] + [np.zeros(0)])
    sharp = [[sharpness(read_image(r.path), box) for box in r.gt.boxes] for r in records]
    flat = np.concatenate([np.asarray(s, float) for s in sharp] + [np.zeros(0)])
    tiny_below = np.percentile(sizes, TINY_PERCENTILE) if len(sizes) else 0.0
    blur_below = np.percentile(flat, BLUR_PERCENTILE) if len(flat) else 0.0
    top, pick = schema.KEYPOINT_INDEX["bud_top"], schema.KEYPOINT_INDEX["picking_point"]
    modes = []
    for record, sharp_values in zip(records, sharp):
        gt = record.gt
        per_shoot = []
        for i, box in enumerate(gt.boxes):
            found = []
            ends = gt.keypoints[i, [top, pick]]
            if (ends[:, 2] != schema.ABSENT).all():
                line = float(np.linalg.norm(ends[0, :2] - ends[1, :2]))
                if line < VERTICAL_SHARE * max(box[2] - box[0], box[3] - box[1]):
                    found.append("near-vertical")
            occlusion = gt.occlusion[i] if np.size(gt.occlusion) else np.nan
            if not np.isnan(occlusion) and schema.occlusion_level(float(occlusion)) in (
                    "moderate", schema.OCCLUSION_HEAVY):
                found.append("occlusion")
            if sharp_values[i] <= blur_below:
                found.append("distance / defocus")
            if (box[0] <= EDGE_PX or box[1] <= EDGE_PX or box[2] >= record.width - EDGE_PX
                    or box[3] >= record.height - EDGE_PX):
                found.append("truncation")
            if _size(box[None])[0] <= tiny_below:
                found.append("tiny")
            per_shoot.append(found or ["other"])
        modes.append(per_shoot)
    return modes


def find_failures(run: ModelRun, modes: list[list[list[str]]]) -> list[Failure]:
    """Every failure of ``run`` (see the module), with the modes of its shoot."""
    failures = []
    for index, (record, pairs) in enumerate(zip(run.images, run.pairs())):
        for g in pairs.missed:
            failures.append(Failure("missed", index, int(g), None, modes[index][g]))
        for d in pairs.false:
            failures.append(Failure("false", index, None, int(d), ["background"]))
        for g, d in zip(pairs.gt, pairs.det):
            if record.gt.classes[g] != record.pred.classes[d]:
                failures.append(Failure("wrong grade", index, int(g), int(d), modes[index][g]))
                continue
            owned = np.asarray(schema.CLASS_KEYPOINT_MASK[int(record.gt.classes[g])])
            errors = normalised_errors(record.pred.keypoints[d][None, :, :2],
                                       record.gt.keypoints[g][None], record.gt.boxes[g][None],
                                       owned)
            if np.isfinite(errors).any() and np.nanmean(errors) > LARGE_ERROR:
                failures.append(Failure("keypoint error", index, int(g), int(d),
                                        modes[index][g]))
    return failures


def failure_counts(failures: list[Failure]) -> dict[str, dict[str, int]]:
    """Kind -> mode -> failures (a failure counts once in each of its modes)."""
    counts = {kind: dict.fromkeys(MODES, 0) for kind in KINDS}
    for failure in failures:
        for mode in failure.modes:
            counts[failure.kind][mode] += 1
    return counts


def _crop(image: np.ndarray, box: np.ndarray) -> np.ndarray:
    """A square crop around ``box`` with half its size of context, resized to CROP_SIDE."""
    x1, y1, x2, y2 = box
    side = max(x2 - x1, y2 - y1) * 1.5 + 8
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    left, top = int(max(0, cx - side / 2)), int(max(0, cy - side / 2))
    crop = image[top:int(cy + side / 2), left:int(cx + side / 2)]
    return cv2.resize(crop, (CROP_SIDE, CROP_SIDE), interpolation=cv2.INTER_AREA)


def failure_tile(run: ModelRun, failure: Failure) -> np.ndarray:
    """Ground truth (left) and prediction (right) around one failure, labelled."""
    record = run.images[failure.image]
    image = read_image(record.path)
    gt = record.gt
    box = gt.boxes[failure.gt] if failure.gt is not None else record.pred.boxes[failure.det]
    truth = draw_shoots(image, gt, labels=False)
    predicted = draw_predictions(image, record.pred.select(record.pred.scores >= run.conf))
    tile = np.concatenate([_crop(truth, box), np.full((CROP_SIDE, 4, 3), 255, np.uint8),
                           _crop(predicted, box)], axis=1)
    caption = np.full((22, tile.shape[1], 3), 255, np.uint8)
    cv2.putText(caption, f"{failure.kind}: {record.path.name}", (4, 16),
                cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([caption, tile], axis=0)


def gallery_images(run: ModelRun, failures: list[Failure], out: Path,
                   prefix: str) -> dict[str, Path]:
    """One grid per mode (at most ``PER_GRID`` failures, in image order); mode -> PNG."""
    written = {}
    for mode in MODES:
        chosen = [f for f in failures if mode in f.modes][:PER_GRID]
        if not chosen:
            continue
        grid = make_grid([failure_tile(run, f) for f in chosen], cols=3, gap=6)
        path = out / f"{prefix}_{mode.replace(' / ', '_').replace(' ', '_')}.png"
        cv2.imwrite(str(path), grid)
        written[mode] = path
    return written


EXAMPLES_PER_BUCKET = 3
EXAMPLE_WIDTH = 260


def _fit_width(image: np.ndarray, width: int = EXAMPLE_WIDTH) -> np.ndarray:
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def example_images(runs: list[ModelRun], out: Path) -> dict[str, dict[str, Path]]:
    """Paper Figs 15-16: per lighting bin and per occlusion level, up to
    ``EXAMPLES_PER_BUCKET`` images (the first in the split that have one), each a row of the
    ground truth and every model's detections at its operating confidence. Returns
    ``{"lighting": {bin: PNG}, "occlusion": {level: PNG}}``."""
    records = runs[0].images if runs else []
    buckets: dict[str, dict[str, list[int]]] = {"lighting": {}, "occlusion": {}}
    for index, record in enumerate(records):
        if record.lighting is not None:
            buckets["lighting"].setdefault(record.lighting, []).append(index)
        levels = {schema.occlusion_level(None if np.isnan(o) else float(o))
                  for o in np.atleast_1d(record.gt.occlusion)}
        for level in sorted(levels - {schema.OCCLUSION_UNKNOWN}):
            buckets["occlusion"].setdefault(level, []).append(index)
    written: dict[str, dict[str, Path]] = {"lighting": {}, "occlusion": {}}
    for key, found in buckets.items():
        for bucket, indices in found.items():
            tiles = []
            for index in indices[:EXAMPLES_PER_BUCKET]:
                image = read_image(records[index].path)
                tiles.append(_fit_width(draw_shoots(image, records[index].gt, labels=False)))
                for run in runs:
                    pred = run.images[index].pred
                    shown = pred.select(pred.scores >= run.conf)
                    tiles.append(_fit_width(draw_predictions(image, shown)))
            path = out / f"examples_{key}_{bucket}.png"
            cv2.imwrite(str(path), make_grid(tiles, cols=1 + len(runs), gap=6))
            written[key][bucket] = path
    return written
