"""Pose of one shoot in the image: its pose lines' lengths and its angles (docs/design.md
section 3).

Image coordinates throughout: x to the right, y down, pixels. Keypoints arrive as a (6, 3)
array of ``x, y, confidence`` in ``schema.KEYPOINT_NAMES`` order; the slots a class does not own
are ignored whatever they hold. An angle that needs a missing keypoint, or a zero-length
vector, is ``None``: never a guess. Outputs are plain Python floats, rounded to
``LENGTH_DECIMALS`` (pixels) and ``ANGLE_DECIMALS`` (degrees), so they go straight into JSON.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from yolopc import schema

LENGTH_DECIMALS = 3
"""Decimals kept on lengths (pixels here, millimetres in ``pose.depth``)."""
ANGLE_DECIMALS = 2
"""Decimals kept on angles, degrees."""


def class_name_of(class_id: int) -> str:
    """The class name of ``class_id`` (0 Bud1, 1 Bud2); ValueError for any other id."""
    if isinstance(class_id, bool) or not isinstance(class_id, (int, np.integer)) or not (
            0 <= class_id < schema.NUM_CLASSES):
        raise ValueError(f"class_id must be an integer in [0, {schema.NUM_CLASSES}), "
                         f"got {class_id!r}")
    return schema.CLASS_NAMES[int(class_id)]


def as_keypoints(keypoints: np.ndarray) -> np.ndarray:
    """``keypoints`` as a (6, 3) float64 array (x, y pixels, confidence); ValueError otherwise."""
    array = np.asarray(keypoints, dtype=np.float64)
    if array.shape != (schema.NUM_KEYPOINTS, 3):
        raise ValueError(f"keypoints must have shape ({schema.NUM_KEYPOINTS}, 3) "
                         f"(x, y, confidence per slot), got {array.shape}")
    return array


def usable_keypoints(class_id: int, keypoints: np.ndarray, kpt_conf: float = 0.5) -> np.ndarray:
    """(6,) bool: the class owns the slot, its confidence is >= kpt_conf, and x, y are finite.

    keypoints: (6, 3) x, y pixels, confidence 0-1. A NaN confidence is never usable.
    """
    owned = np.array(schema.CLASS_KEYPOINT_MASK[schema.CLASS_IDS[class_name_of(class_id)]])
    array = as_keypoints(keypoints)
    finite = np.isfinite(array[:, 0]) & np.isfinite(array[:, 1])
    with np.errstate(invalid="ignore"):
        confident = array[:, 2] >= kpt_conf
    return owned & finite & confident


def _vector(start: Sequence[float], end: Sequence[float]) -> np.ndarray:
    return np.asarray(end, dtype=np.float64) - np.asarray(start, dtype=np.float64)


def _rounded(value: float, decimals: int) -> float:
    """``value`` rounded, as a plain float, with -0.0 turned into 0.0."""
    return round(float(value), decimals) + 0.0


def signed_angle_from_up_deg(start_xy: Sequence[float], end_xy: Sequence[float]) -> float | None:
    """Signed angle in degrees of the vector start -> end from the image's upward vertical (0, -1).

    start_xy, end_xy: (2,) x, y pixels. 0 = pointing up, positive = leaning right (x grows),
    90 = pointing right, 180 = pointing straight down; range (-180, 180]. None when the points
    coincide or are not finite. Not rounded.
    """
    dx, dy = _vector(start_xy, end_xy)
    if not (math.isfinite(dx) and math.isfinite(dy)) or (dx == 0.0 and dy == 0.0):
        return None
    angle = math.degrees(math.atan2(dx, -dy))
    return 180.0 if angle <= -180.0 else angle + 0.0


def angle_between_deg(u: Sequence[float], v: Sequence[float]) -> float | None:
    """Unsigned angle in degrees, in [0, 180], between two vectors of the same length (2-D or 3-D).

    None when either vector has zero length or holds a non-finite value. Not rounded.
    """
    a, b = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"vectors must be 1-D of equal length, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return None
    norm_a, norm_b = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if norm_a == 0.0 or norm_b == 0.0:
        return None
    a, b = a / norm_a, b / norm_b
    # atan2 of |sin| and cos stays accurate near 0 and 180 degrees, where acos does not.
    sine = float(np.linalg.norm(b - a * float(a @ b)))
    return math.degrees(math.atan2(sine, float(a @ b)))


def segment_length(start: Sequence[float], end: Sequence[float]) -> float | None:
    """Euclidean distance between two points (any dimension, any unit); 0.0 when they coincide.

    None when a coordinate is not finite. Not rounded.
    """
    delta = _vector(start, end)
    if not np.all(np.isfinite(delta)):
        return None
    return float(np.linalg.norm(delta))


def measured_lines(class_name: str) -> tuple[schema.PoseLine, ...]:
    """The class's pose lines (``schema.POSE_LINES``) followed by the overall pose line."""
    return (*schema.POSE_LINES[class_name], schema.OVERALL_POSE_LINE)


def spread_angles(class_name: str, points: dict[str, np.ndarray]) -> dict[str, float | None]:
    """Unrounded leaf spreads, degrees, from the points that are known (2-D or 3-D).

    ``leaf1_spread_deg`` for every class, ``leaf2_spread_deg`` for Bud2 only: the angle between
    the bud direction (leaf1_base -> bud_top) and the leaf's direction (its base -> its top).
    """
    spreads = {"leaf1_spread_deg": _angle_of(points, ("leaf1_base", "bud_top"),
                                             ("leaf1_base", "leaf1_top"))}
    if class_name == "Bud2":
        spreads["leaf2_spread_deg"] = _angle_of(points, ("leaf1_base", "bud_top"),
                                                ("leaf2_base", "leaf2_top"))
    return spreads


def _angle_of(points: dict[str, np.ndarray], first: tuple[str, str],
              second: tuple[str, str]) -> float | None:
    if not all(name in points for name in (*first, *second)):
        return None
    return angle_between_deg(_vector(points[first[0]], points[first[1]]),
                             _vector(points[second[0]], points[second[1]]))


def shoot_pose(class_id: int, keypoints: np.ndarray, kpt_conf: float = 0.5) -> dict[str, Any]:
    """The image pose of one shoot: angles in degrees, pose-line lengths in pixels.

    keypoints: (6, 3) x, y pixels, confidence 0-1 (slots in schema order; slots the class does
    not own are ignored). A keypoint is usable when its class owns the slot, its confidence is
    >= kpt_conf, and x, y are finite. Returns::

        {"overall_angle_deg": float | None,   # picking_point -> bud_top, from up, (-180, 180]
         "leaf1_spread_deg": float | None,    # [0, 180]
         "leaf2_spread_deg": float | None,    # Bud2 only: the key is absent for Bud1
         "lengths_px": {line name: float | None, ..., "overall_pose_line": float | None},
         "missing_keypoints": [owned keypoint names that are not usable, schema order]}
    """
    class_name = class_name_of(class_id)
    array = as_keypoints(keypoints)
    usable = usable_keypoints(class_id, array, kpt_conf)
    points = {name: array[i, :2] for i, name in enumerate(schema.KEYPOINT_NAMES) if usable[i]}

    overall = None
    if "picking_point" in points and "bud_top" in points:
        overall = signed_angle_from_up_deg(points["picking_point"], points["bud_top"])
    if overall is not None:
        overall = _rounded(overall, ANGLE_DECIMALS)
        overall = 180.0 if overall == -180.0 else overall
    result: dict[str, Any] = {"overall_angle_deg": overall}
    for key, angle in spread_angles(class_name, points).items():
        result[key] = None if angle is None else _rounded(angle, ANGLE_DECIMALS)

    lengths: dict[str, float | None] = {}
    for line in measured_lines(class_name):
        length = None
        if line.start in points and line.end in points:
            length = segment_length(points[line.start], points[line.end])
        lengths[line.name] = None if length is None else _rounded(length, LENGTH_DECIMALS)
    result["lengths_px"] = lengths
    result["missing_keypoints"] = [name for name in schema.CLASS_KEYPOINTS[class_name]
                                   if name not in points]
    return result
