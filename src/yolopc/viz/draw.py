"""Drawing labelled or predicted shoots on images, in the paper's colours, and image grids.

Images are (H, W, 3) uint8 BGR; ``schema`` colours are RGB and are converted here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.detections import Detections


def bgr(colour: str) -> tuple[int, int, int]:
    """BGR triple of a colour named in ``schema.COLOURS_RGB``."""
    red, green, blue = schema.COLOURS_RGB[colour]
    return blue, green, red


def _present(class_id: int, keypoints: np.ndarray) -> np.ndarray:
    """(6,) bool: the slots the class owns and that are labelled (visibility not absent)."""
    owned = np.asarray(schema.CLASS_KEYPOINT_MASK[class_id])
    return owned & (keypoints[:, 2] != schema.ABSENT)


def default_line_width(image: np.ndarray) -> int:
    """Pixels of line width that read well at any size: 0.3% of the mean side, at least 2."""
    height, width = image.shape[:2]
    return max(2, round((height + width) / 2 * 0.003))


def draw_shoots(
    image_bgr: np.ndarray,
    shoots: Shoots,
    scores: Sequence[float] | None = None,
    line_width: int | None = None,
    labels: bool = True,
    tags: Sequence[str] | None = None,
) -> np.ndarray:
    """A copy of the image with every shoot drawn; the input is left unchanged.

    Boxes in the class colour with the class name (and score, when ``scores`` (N,) is given);
    ``tags`` (N,), e.g. ``#12`` track ids, go before the class name;
    the class's pose lines in their colours; keypoints as circles in their paper colours, filled
    when visible, hollow when occluded. Absent keypoints, and slots the class does not own, are
    never drawn. Keypoints go on top of lines, lines on top of boxes.
    """
    canvas = image_bgr.copy()
    thickness = line_width or default_line_width(canvas)
    radius = thickness + 2

    for index, (class_id, box) in enumerate(zip(shoots.classes, shoots.boxes)):
        name = schema.CLASS_NAMES[int(class_id)]
        colour = bgr(schema.CLASS_COLOURS[name])
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        cv2.rectangle(canvas, (x1, y1), (x2, y2), colour, thickness)
        if labels:
            text = name if scores is None else f"{name} {scores[index]:.2f}"
            if tags is not None and tags[index]:
                text = f"{tags[index]} {text}"
            _draw_label(canvas, text, (x1, y1), colour, thickness)

    for class_id, keypoints in zip(shoots.classes, shoots.keypoints):
        present = _present(int(class_id), keypoints)
        for line in schema.POSE_LINES[schema.CLASS_NAMES[int(class_id)]]:
            start, end = schema.KEYPOINT_INDEX[line.start], schema.KEYPOINT_INDEX[line.end]
            if present[start] and present[end]:
                cv2.line(
                    canvas,
                    _pixel(keypoints[start]),
                    _pixel(keypoints[end]),
                    bgr(line.colour),
                    max(1, thickness - 1),
                )

    for class_id, keypoints in zip(shoots.classes, shoots.keypoints):
        present = _present(int(class_id), keypoints)
        for slot, name in enumerate(schema.KEYPOINT_NAMES):
            if not present[slot]:
                continue
            fill = cv2.FILLED if keypoints[slot, 2] == schema.VISIBLE else max(1, thickness // 2)
            colour = bgr(schema.KEYPOINT_COLOURS[name])
            cv2.circle(canvas, _pixel(keypoints[slot]), radius, colour, fill)
    return canvas


def draw_predictions(image_bgr: np.ndarray, detections: Detections, kpt_conf: float = 0.5,
                     angles: Sequence[float | None] | None = None,
                     line_width: int | None = None,
                     track_ids: Sequence[int] | None = None) -> np.ndarray:
    """A copy of the image with predicted shoots: boxes with grade and confidence (and
    ``#id`` from ``track_ids`` (M,), where above 0), keypoints
    at or above ``kpt_conf`` with their pose lines, and each shoot's overall angle from
    ``angles`` (degrees, None for a shoot without one) written under its box (``+12 deg``: the
    tip leans right)."""
    keypoints = detections.keypoints.copy()
    usable = keypoints[..., 2] >= kpt_conf
    keypoints[..., 2] = np.where(usable, schema.VISIBLE, schema.ABSENT)
    shoots = Shoots(classes=detections.classes, boxes=detections.boxes, keypoints=keypoints,
                    occlusion=np.full(len(detections), np.nan))
    tags = None if track_ids is None else [f"#{int(i)}" if i > 0 else "" for i in track_ids]
    canvas = draw_shoots(image_bgr, shoots, scores=list(detections.scores),
                         line_width=line_width, tags=tags)
    thickness = line_width or default_line_width(canvas)
    for class_id, box, angle in zip(detections.classes, detections.boxes,
                                    angles or [None] * len(detections)):
        if angle is None:
            continue
        colour = bgr(schema.CLASS_COLOURS[schema.CLASS_NAMES[int(class_id)]])
        _draw_label(canvas, f"{angle:+.0f} deg", (int(box[0]), int(box[3])), colour, thickness,
                    below=True)
    return canvas


def _pixel(keypoint: np.ndarray) -> tuple[int, int]:
    """The (column, row) of the pixel holding a keypoint's (x, y)."""
    return int(math.floor(keypoint[0])), int(math.floor(keypoint[1]))


def _draw_label(
    canvas: np.ndarray, text: str, corner: tuple[int, int], colour: tuple, thickness: int,
    below: bool = False,
) -> None:
    """White text on a filled tab in ``colour``, above the box corner (inside when no room);
    with ``below``, under the corner (inside when no room)."""
    font_scale = thickness / 3
    font_thickness = max(1, thickness - 1)
    (text_w, text_h), baseline = cv2.getTextSize(
        text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, font_thickness
    )
    x, y = corner
    tab_h = text_h + baseline
    if below:
        top = y if y + tab_h <= canvas.shape[0] else y - tab_h
    else:
        top = y - tab_h if y - tab_h >= 0 else y
    cv2.rectangle(canvas, (x, top), (x + text_w, top + text_h + baseline), colour, cv2.FILLED)
    cv2.putText(
        canvas,
        text,
        (x, top + text_h),
        cv2.FONT_HERSHEY_SIMPLEX,
        font_scale,
        (255, 255, 255),
        font_thickness,
        cv2.LINE_AA,
    )


def make_grid(
    images: Sequence[np.ndarray], cols: int, gap: int = 2, background: int = 255
) -> np.ndarray:
    """Tile (H, W, 3) images row by row, ``cols`` per row, ``gap`` pixels apart.

    Every cell is as large as the largest image; an image sits in its cell's top-left corner.
    Image ``i`` starts at row ``(i // cols) * (cell_h + gap)``, column
    ``(i % cols) * (cell_w + gap)``.
    """
    if not images:
        raise ValueError("make_grid needs at least one image")
    cols = max(1, min(cols, len(images)))
    rows = math.ceil(len(images) / cols)
    cell_h = max(image.shape[0] for image in images)
    cell_w = max(image.shape[1] for image in images)
    grid = np.full(
        (rows * cell_h + (rows - 1) * gap, cols * cell_w + (cols - 1) * gap, 3),
        background,
        np.uint8,
    )
    for index, image in enumerate(images):
        top = (index // cols) * (cell_h + gap)
        left = (index % cols) * (cell_w + gap)
        grid[top : top + image.shape[0], left : left + image.shape[1]] = image
    return grid
