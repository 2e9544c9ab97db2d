"""Shoots in 3D: keypoints back-projected with a depth map and pinhole intrinsics (docs/design.md
section 3).

Pixel convention (the same as ``yolopc.data.synth``): pixel (col, row) covers
``[col, col + 1) x [row, row + 1)``, so a keypoint at (u, v) reads the depth pixel
``col = floor(u), row = floor(v)`` and the window around it; the pinhole model uses (u, v)
itself: ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy``. The camera frame is x right, y down,
z forward (away from the camera); all 3D outputs are millimetres, rounded to
``LENGTH_DECIMALS``, angles degrees rounded to ``ANGLE_DECIMALS``.

A depth is valid when it is finite and above 0 (0 is how depth cameras say "no reading").

Which depths of the window count (``surface``): ``"nearest"`` (the default) keeps the nearest
surface, the valid depths within ``NEAREST_TOLERANCE_MM`` of the window's
``NEAREST_MIN_PIXELS``-th nearest one, and takes their median; ``"median"`` takes the median of
every valid depth. A shoot stands in front of the leaves behind it and its stem is a few pixels
wide, so a picking point a few pixels off the stem reads the stem with ``"nearest"`` and the
leaves 100-200 mm behind it with ``"median"`` (docs/keypoints.md, "Picking points in 3D").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.pose.geometry import (
    ANGLE_DECIMALS,
    LENGTH_DECIMALS,
    angle_between_deg,
    as_keypoints,
    class_name_of,
    measured_lines,
    segment_length,
)

DEPTH_UNIT_SCALE: dict[str, float] = {"mm": 1.0, "m": 1000.0}
"""Factor that turns a depth map in the camera's ``depth_unit`` into millimetres."""
CAMERA_UP = (0.0, -1.0, 0.0)
"""The camera's up direction (its -Y axis), used when no gravity vector is given."""

DEPTH_WINDOW = 15
"""Side of the square window (pixels, odd) a keypoint's depth is read in."""
SURFACES = ("nearest", "median")
"""How the window's depths become one: the median of its nearest surface, or of all of them."""
NEAREST_TOLERANCE_MM = 20.0
"""Depths up to this far behind the nearest one belong to the nearest surface (mm)."""
NEAREST_MIN_PIXELS = 3
"""The nearest surface starts at the window's 3rd-nearest valid depth, so one or two stray
near readings (a depth camera's "flying pixels" at edges) do not make a surface."""

REASON_LOW_CONFIDENCE = "below keypoint confidence"
REASON_NOT_FINITE = "keypoint position is not finite"
REASON_OUTSIDE = "outside the depth map"


def _reason_no_depth(window: int) -> str:
    return f"no valid depth in the {window}x{window} window"


FOCAL_RANGE = (1.0, 1e6)
"""The focal lengths ``fx``, ``fy`` a camera may have, pixels (a phone: about 3000)."""
CENTRE_LIMIT = 1e6
"""The farthest the principal point ``cx``, ``cy`` may lie from the image origin, pixels."""


def check_intrinsics(camera: Mapping[str, Any]) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) pixels from ``camera``; ``ValueError`` saying what is wrong when one is
    missing, not a number, not finite, or out of range (``FOCAL_RANGE``, ``CENTRE_LIMIT``), so
    no 3D value can overflow."""
    missing = [key for key in ("fx", "fy", "cx", "cy") if key not in camera]
    if missing:
        raise ValueError(f"camera is missing {', '.join(missing)} (needs fx, fy, cx, cy)")
    values = []
    for key in ("fx", "fy", "cx", "cy"):
        value = camera[key]
        try:
            number = float(value) if not isinstance(value, bool) else math.nan
        except (TypeError, ValueError, OverflowError):
            number = math.nan
        if not math.isfinite(number):
            raise ValueError(f"camera {key} must be a finite number, got {value!r}")
        values.append(number)
    fx, fy, cx, cy = values
    low, high = FOCAL_RANGE
    for key, focal in (("fx", fx), ("fy", fy)):
        if not low <= focal <= high:
            raise ValueError(f"camera {key}={focal:g} is not a focal length in pixels "
                             f"({low:g} to {high:g})")
    for key, centre in (("cx", cx), ("cy", cy)):
        if abs(centre) > CENTRE_LIMIT:
            raise ValueError(f"camera {key}={centre:g} is not a principal point in pixels "
                             f"(within {CENTRE_LIMIT:g} of the origin)")
    return fx, fy, cx, cy


def _intrinsics(camera: Mapping[str, float], depth_mm: np.ndarray) -> tuple[float, ...]:
    """(fx, fy, cx, cy, scale to mm) from ``camera``, checked against the depth map's size."""
    fx, fy, cx, cy = check_intrinsics(camera)
    height, width = depth_mm.shape
    if "width" in camera or "height" in camera:
        cam_w, cam_h = camera.get("width", width), camera.get("height", height)
        if (int(cam_w), int(cam_h)) != (width, height):
            raise ValueError(f"camera is {cam_w}x{cam_h} (width x height) but the depth map "
                             f"is {width}x{height}")
    unit = camera.get("depth_unit", "mm")
    if unit not in DEPTH_UNIT_SCALE:
        raise ValueError(f"unknown depth_unit {unit!r}; choose one of "
                         f"{', '.join(DEPTH_UNIT_SCALE)}")
    return fx, fy, cx, cy, DEPTH_UNIT_SCALE[unit]


def _depth_map(depth_mm: np.ndarray) -> np.ndarray:
    depth = np.asarray(depth_mm)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"depth map must be a non-empty (H, W) array, got shape {depth.shape}")
    return depth


def _check_window(window: int, surface: str = "nearest") -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or (
            window < 1 or window % 2 == 0):
        raise ValueError(f"window must be a positive odd integer, got {window!r}")
    if surface not in SURFACES:
        raise ValueError(f"surface must be one of {', '.join(SURFACES)}, got {surface!r}")
    return int(window)


def window_depth(values_mm: np.ndarray, surface: str = "nearest") -> float:
    """One depth (mm) from the valid depths (mm, non-empty) of a window: the median of its
    nearest surface (``"nearest"``, see the module) or of all of them (``"median"``)."""
    if surface == "median" or values_mm.size <= NEAREST_MIN_PIXELS:
        return float(np.median(values_mm))
    nearest = np.partition(values_mm, NEAREST_MIN_PIXELS - 1)[NEAREST_MIN_PIXELS - 1]
    return float(np.median(values_mm[values_mm <= nearest + NEAREST_TOLERANCE_MM]))


def _point(u: float, v: float, depth: np.ndarray, intrinsics: tuple[float, ...],
           window: int, surface: str) -> tuple[np.ndarray | None, str | None]:
    """Unrounded (3,) camera-frame point in mm of pixel position (u, v), or (None, reason)."""
    if not (math.isfinite(u) and math.isfinite(v)):
        return None, REASON_NOT_FINITE
    fx, fy, cx, cy, scale = intrinsics
    height, width = depth.shape
    col, row = math.floor(u), math.floor(v)
    if not (0 <= col < width and 0 <= row < height):
        return None, REASON_OUTSIDE
    half = window // 2
    patch = depth[max(0, row - half):row + half + 1, max(0, col - half):col + half + 1]
    values = patch.astype(np.float64).ravel() * scale
    values = values[np.isfinite(values) & (values > 0)]
    if values.size == 0:
        return None, _reason_no_depth(window)
    z = window_depth(values, surface)
    return np.array([(u - cx) * z / fx, (v - cy) * z / fy, z]), None


def _listed(vector: np.ndarray) -> list[float]:
    return [round(float(value), LENGTH_DECIMALS) + 0.0 for value in vector]


def back_project(u: float, v: float, depth_mm: np.ndarray, camera: Mapping[str, float],
                 window: int = DEPTH_WINDOW, surface: str = "nearest",
                 ) -> tuple[list[float] | None, str | None]:
    """Pixel position (u, v) (x right, y down, pixels) -> camera-frame [X, Y, Z] in mm.

    depth_mm: (H, W) any numeric dtype, in the camera's ``depth_unit`` (mm unless it says "m");
    camera: fx, fy, cx, cy, optionally width, height (must match the map: ValueError otherwise)
    and depth_unit. Z comes from the valid depths in the ``window`` x ``window`` square (odd)
    centred on pixel (floor(u), floor(v)), clipped to the image: the median of their nearest
    surface, or of all of them with ``surface="median"`` (:func:`window_depth`). Returns
    (point, None), or (None, reason): "outside the depth map", "no valid depth in the 15x15
    window", "keypoint position is not finite".
    """
    depth = _depth_map(depth_mm)
    point, reason = _point(float(u), float(v), depth, _intrinsics(camera, depth),
                           _check_window(window, surface), surface)
    return (None, reason) if point is None else (_listed(point), None)


def back_project_points(points_xy: np.ndarray, depth_mm: np.ndarray,
                        camera: Mapping[str, float], window: int = DEPTH_WINDOW,
                        surface: str = "nearest") -> np.ndarray:
    """Many pixel positions at once: (N, 2) (x right, y down, pixels) -> (N, 3) [X, Y, Z] mm.

    The points of :func:`back_project` (same depth map, camera, window and surface), unrounded,
    with a
    row of NaN where a position has no 3D point (not finite, outside the map, no valid depth
    in its window).
    """
    depth = _depth_map(depth_mm)
    intrinsics = _intrinsics(camera, depth)
    window = _check_window(window, surface)
    points = np.asarray(points_xy, np.float64).reshape(-1, 2)
    out = np.full((len(points), 3), np.nan)
    for i, (u, v) in enumerate(points):
        point, _ = _point(float(u), float(v), depth, intrinsics, window, surface)
        if point is not None:
            out[i] = point
    return out


def _up_direction(gravity: Sequence[float] | None) -> np.ndarray:
    """Unit "up" in the camera frame: -gravity normalised, or the camera's -Y axis."""
    if gravity is None:
        return np.array(CAMERA_UP)
    vector = np.asarray(gravity, dtype=np.float64)
    norm = float(np.linalg.norm(vector)) if vector.shape == (3,) else 0.0
    if not math.isfinite(norm) or norm == 0.0:
        raise ValueError(f"gravity must be a finite, non-zero 3-vector (camera frame, pointing "
                         f"down), got {gravity!r}")
    return -vector / norm


def shoot_3d(class_id: int, keypoints: np.ndarray, depth_mm: np.ndarray,
             camera: Mapping[str, float], kpt_conf: float = 0.5, window: int = DEPTH_WINDOW,
             gravity: Sequence[float] | None = None, surface: str = "nearest") -> dict[str, Any]:
    """One shoot in 3D, camera frame, millimetres.

    keypoints: (6, 3) x, y pixels, confidence (schema order; slots the class does not own are
    ignored); depth_mm, camera, window, surface: as in :func:`back_project`; gravity: optional (3,)
    vector pointing down in the camera frame (any length). Keypoints below ``kpt_conf`` or with
    non-finite x, y are never back-projected. Returns::

        {"keypoints_mm": {owned name: [X, Y, Z] | None},
         "picking_point_3d_mm": [X, Y, Z] | None,
         "overall_vector_mm": [dx, dy, dz] | None,    # picking_point -> bud_top
         "overall_angle_3d_deg": float | None,        # unsigned, [0, 180], to "up": -gravity
                                                      # normalised, else the camera's -Y axis
         "lengths_mm": {line name: float | None, ..., "overall_pose_line": float | None},
         "reasons": {owned name without a 3D point: why}}
    """
    class_name = class_name_of(class_id)
    array = as_keypoints(keypoints)
    depth = _depth_map(depth_mm)
    intrinsics = _intrinsics(camera, depth)
    window = _check_window(window, surface)
    up = _up_direction(gravity)

    points: dict[str, np.ndarray] = {}
    reasons: dict[str, str] = {}
    for name in schema.CLASS_KEYPOINTS[class_name]:
        x, y, confidence = array[schema.KEYPOINT_INDEX[name]]
        if not confidence >= kpt_conf:  # a NaN confidence fails too
            reasons[name] = REASON_LOW_CONFIDENCE
            continue
        if not (math.isfinite(x) and math.isfinite(y)):
            reasons[name] = REASON_NOT_FINITE
            continue
        point, reason = _point(float(x), float(y), depth, intrinsics, window, surface)
        if point is None:
            reasons[name] = reason
        else:
            points[name] = point

    vector = angle = None
    if "picking_point" in points and "bud_top" in points:
        vector = points["bud_top"] - points["picking_point"]
        angle = angle_between_deg(vector, up)
    lengths: dict[str, float | None] = {}
    for line in measured_lines(class_name):
        length = None
        if line.start in points and line.end in points:
            length = segment_length(points[line.start], points[line.end])
        lengths[line.name] = None if length is None else round(length, LENGTH_DECIMALS)

    return {
        "keypoints_mm": {name: _listed(points[name]) if name in points else None
                         for name in schema.CLASS_KEYPOINTS[class_name]},
        "picking_point_3d_mm": _listed(points["picking_point"]) if "picking_point" in points
        else None,
        "overall_vector_mm": None if vector is None else _listed(vector),
        "overall_angle_3d_deg": None if angle is None else round(angle, ANGLE_DECIMALS) + 0.0,
        "lengths_mm": lengths,
        "reasons": reasons,
    }
