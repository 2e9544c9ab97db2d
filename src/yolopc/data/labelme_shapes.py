"""Shapes of one Labelme file into shoots: shape checks and the grouping of points into boxes.

Every shape that cannot be used is reported as a :class:`Problem` naming the file and the
shape; the valid shapes of a partly broken file are kept.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.data.labels import LabelResolver

# Problem kinds of shapes: the machine-readable names that manifest.json and the summary use.
UNKNOWN_LABEL = "unknown_label"
NON_RECTANGLE_BOX = "non_rectangle_box"
BAD_SHAPE = "bad_shape"
KEYPOINT_NOT_OWNED = "keypoint_not_owned"
DUPLICATE_KEYPOINT = "duplicate_keypoint"
POINT_OUTSIDE_BOXES = "point_outside_boxes"
POINTS_WITHOUT_BOX = "points_without_box"
OUTSIDE_IMAGE = "outside_image"
BAD_OCCLUSION = "bad_occlusion"

_OCCLUSION = re.compile(r"occlu(?:sion|ded)\s*[=:]\s*([0-9]*\.?[0-9]+)\s*(%?)", re.IGNORECASE)
_OCCLUDED_FLAGS = ("occluded", "hidden", "invisible")


@dataclass
class Problem:
    """A shape the converter could not use (``action="skipped"``) or a decision it made
    (``action="kept"``), with the file and shape it concerns."""

    file: str
    shape: str
    kind: str
    problem: str
    action: str = "skipped"

    def to_dict(self) -> dict[str, str]:
        return {"file": self.file, "shape": self.shape, "kind": self.kind,
                "problem": self.problem, "action": self.action}


@dataclass
class GroupingOptions:
    """How shoots are formed when the file alone does not say.

    ``box_from="keypoints"`` makes a box around points that no rectangle claims (crop data sets),
    grown by ``box_margin`` of its width and height on each side, of class ``default_class``
    (``"auto"``: Bud2 when a second-leaf point is present, else Bud1).
    """

    box_from: str | None = None
    box_margin: float = 0.1
    default_class: str = "auto"


@dataclass
class _Point:
    where: str
    keypoint: str
    x: float
    y: float
    visibility: int
    group_id: Any


@dataclass
class _Shoot:
    class_name: str
    box: list[float]
    occlusion: float | None
    group_id: Any
    shape: str
    points: dict[str, _Point] = field(default_factory=dict)


def _describe(index: int, shape: dict[str, Any]) -> str:
    label = shape.get("label", "")
    kind = shape.get("shape_type") or "polygon"
    return f"shape #{index} {kind} {label!r}"


def _points_of(shape: dict[str, Any]) -> np.ndarray | None:
    try:
        points = np.asarray(shape.get("points"), np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        return None
    if len(points) == 0 or not np.isfinite(points).all():
        return None
    return points


def _occlusion_of(description: Any, rel: str, where: str, problems: list[Problem]) -> float | None:
    match = _OCCLUSION.search(description) if isinstance(description, str) else None
    if match is None:
        return None
    value = float(match.group(1))
    if match.group(2) == "%" or value > 1.0:
        value /= 100.0
    if not 0.0 <= value <= 1.0:
        problems.append(Problem(rel, where, BAD_OCCLUSION,
                                f"occlusion {match.group(0)!r} is not within 0-100%; ignored",
                                "kept"))
        return None
    return value


def _is_occluded(flags: Any) -> bool:
    return isinstance(flags, dict) and any(bool(flags.get(k)) for k in _OCCLUDED_FLAGS)


def _contains(box: list[float], x: float, y: float) -> bool:
    x1, y1, x2, y2 = box
    tol_x = max(2.0, 0.02 * (x2 - x1))
    tol_y = max(2.0, 0.02 * (y2 - y1))
    return x1 - tol_x <= x <= x2 + tol_x and y1 - tol_y <= y <= y2 + tol_y


def _claim(point: _Point, shoots: list[_Shoot]) -> _Shoot | None:
    """The box that takes an ungrouped point: among the boxes containing it, one whose class owns
    the keypoint and still lacks it, then one that lacks it, then any; nearest centre first."""
    candidates = [s for s in shoots if _contains(s.box, point.x, point.y)]
    if not candidates:
        return None

    def rank(shoot: _Shoot) -> tuple[int, int, float]:
        owns = point.keypoint in schema.CLASS_KEYPOINTS[shoot.class_name]
        lacks = point.keypoint not in shoot.points
        cx, cy = (shoot.box[0] + shoot.box[2]) / 2, (shoot.box[1] + shoot.box[3]) / 2
        return (not (owns and lacks), not lacks, (cx - point.x) ** 2 + (cy - point.y) ** 2)

    return min(candidates, key=rank)


def _add_point(shoot: _Shoot, point: _Point, rel: str, problems: list[Problem]) -> None:
    where = point.where
    if point.keypoint not in schema.CLASS_KEYPOINTS[shoot.class_name]:
        problems.append(Problem(rel, where, KEYPOINT_NOT_OWNED,
                                f"a {shoot.class_name} has no {point.keypoint} ({shoot.shape})"))
    elif point.keypoint in shoot.points:
        first = shoot.points[point.keypoint].where
        problems.append(Problem(rel, where, DUPLICATE_KEYPOINT,
                                f"{shoot.shape} already has {point.keypoint} ({first}); "
                                "the first one is kept"))
    else:
        shoot.points[point.keypoint] = point


def _box_around(points: list[_Point], options: GroupingOptions, width: int, height: int
                ) -> list[float]:
    xs = [p.x for p in points]
    ys = [p.y for p in points]
    w, h = max(xs) - min(xs), max(ys) - min(ys)
    mx, my = options.box_margin * max(w, 1.0), options.box_margin * max(h, 1.0)
    return [max(0.0, min(xs) - mx), max(0.0, min(ys) - my),
            min(float(width), max(xs) + mx), min(float(height), max(ys) + my)]


def _class_for(points: list[_Point], options: GroupingOptions) -> str:
    if options.default_class != "auto":
        return options.default_class
    second = {"leaf2_top", "leaf2_base"}
    return "Bud2" if any(p.keypoint in second for p in points) else "Bud1"


def _drawn_as(expected: str, shape: dict[str, Any], kind: str, message: str, rel: str,
              where: str, problems: list[Problem]) -> bool:
    """Whether ``shape`` is of Labelme's ``expected`` type; if not, a problem of ``kind``
    (``message`` with the shape's type in its ``{}``)."""
    shape_type = shape.get("shape_type") or "polygon"
    if shape_type == expected:
        return True
    problems.append(Problem(rel, where, kind, message.format(shape_type)))
    return False


def _box_shape(shape: dict[str, Any], label: Any, coords: np.ndarray, rel: str, where: str,
               width: int, height: int, problems: list[Problem]) -> _Shoot | None:
    """A rectangle of a grade: its shoot (box clipped to the image), or None and a problem."""
    if not _drawn_as("rectangle", shape, NON_RECTANGLE_BOX, f"{label.name} drawn as a {{}}; "
                     "boxes must be rectangles", rel, where, problems):
        return None
    x1, y1 = np.clip(coords.min(axis=0), 0, (width, height))
    x2, y2 = np.clip(coords.max(axis=0), 0, (width, height))
    if x2 - x1 < 1 or y2 - y1 < 1:
        extent = coords.max(axis=0) - coords.min(axis=0)
        kind, why = ((BAD_SHAPE, "box has no area") if (extent < 1).any()
                     else (OUTSIDE_IMAGE, "box lies outside the image"))
        problems.append(Problem(rel, where, kind, why))
        return None
    occlusion = _occlusion_of(shape.get("description"), rel, where, problems)
    return _Shoot(label.name, [float(x1), float(y1), float(x2), float(y2)], occlusion,
                  shape.get("group_id"), where)


def _point_shape(shape: dict[str, Any], label: Any, coords: np.ndarray, rel: str, where: str,
                 width: int, height: int, problems: list[Problem]) -> _Point | None:
    """A keypoint: its point (inside the image), or None and a problem."""
    if not _drawn_as("point", shape, BAD_SHAPE, f"keypoint {label.name} drawn as a {{}}; "
                     "keypoints must be points", rel, where, problems):
        return None
    x, y = (float(v) for v in coords[0])
    if not (0 <= x <= width and 0 <= y <= height):
        problems.append(Problem(rel, where, OUTSIDE_IMAGE,
                                f"point ({x:.1f}, {y:.1f}) lies outside the "
                                f"{width}x{height} image"))
        return None
    visibility = schema.OCCLUDED if _is_occluded(shape.get("flags")) else schema.VISIBLE
    return _Point(where, label.name, x, y, visibility, shape.get("group_id"))


def _read_shapes(record: dict[str, Any], width: int, height: int, rel: str,
                 resolver: LabelResolver, problems: list[Problem]
                 ) -> tuple[list[_Shoot], list[_Point]]:
    """The file's grade rectangles and keypoints; every other shape is a problem."""
    shoots: list[_Shoot] = []
    points: list[_Point] = []
    size = (width, height)
    for index, shape in enumerate(record.get("shapes") or []):
        if not isinstance(shape, dict):
            problems.append(Problem(rel, f"shape #{index}", BAD_SHAPE,
                                           "not a shape object"))
            continue
        where = _describe(index, shape)
        label = resolver.resolve(str(shape.get("label", "")))
        coords = _points_of(shape)
        if label.kind == "unknown":
            problems.append(Problem(rel, where, UNKNOWN_LABEL,
                                           f"unknown label {label.name!r} (use --map FROM=TO)"))
        elif coords is None:
            problems.append(Problem(rel, where, BAD_SHAPE, "no valid coordinates"))
        elif label.kind == "class":
            shoot = _box_shape(shape, label, coords, rel, where, *size, problems)
            shoots += [shoot] if shoot is not None else []
        else:
            point = _point_shape(shape, label, coords, rel, where, *size, problems)
            points += [point] if point is not None else []
    return shoots, points


def _unclaimed_points(leftover: list[_Point], shoots: list[_Shoot], rel: str,
                      options: GroupingOptions, width: int, height: int,
                      problems: list[Problem]) -> None:
    """Points that no box claims: boxes made around them (``box_from="keypoints"``, one per
    ``group_id``), or a problem each."""
    if options.box_from == "keypoints":
        groups: dict[Any, list[_Point]] = {}
        for point in leftover:
            groups.setdefault(point.group_id, []).append(point)
        for group_id, members in groups.items():
            class_name = _class_for(members, options)
            shoot = _Shoot(class_name, _box_around(members, options, width, height), None,
                           group_id, f"box from {len(members)} keypoints (group {group_id})")
            for point in members:
                _add_point(shoot, point, rel, problems)
            shoots.append(shoot)
        return
    for point in leftover:
        if not shoots:
            problems.append(Problem(rel, point.where, POINTS_WITHOUT_BOX,
                                    "the file has points but no box; use --box-from "
                                    "keypoints to make boxes from them"))
        else:
            problems.append(Problem(rel, point.where, POINT_OUTSIDE_BOXES,
                                    f"point ({point.x:.1f}, {point.y:.1f}) lies in no box"))


def shapes_to_shoots(record: dict[str, Any], width: int, height: int, rel: str,
                     resolver: LabelResolver, options: GroupingOptions,
                     problems: list[Problem]) -> Shoots:
    """The shoots of a Labelme ``record`` whose image is ``width`` x ``height``: each grade
    rectangle with the keypoints it claims (same ``group_id``, else the smallest box holding
    the point); every shape that cannot be used is appended to ``problems`` (file ``rel``)."""
    shoots, points = _read_shapes(record, width, height, rel, resolver, problems)
    by_group: dict[Any, list[_Shoot]] = {}
    for shoot in shoots:
        if shoot.group_id is not None:
            by_group.setdefault(shoot.group_id, []).append(shoot)

    leftover: list[_Point] = []
    for point in points:
        owners = by_group.get(point.group_id, []) if point.group_id is not None else []
        if len(owners) == 1:
            _add_point(owners[0], point, rel, problems)
            continue
        owner = _claim(point, owners or shoots)
        if owner is not None:
            _add_point(owner, point, rel, problems)
        else:
            leftover.append(point)
    if leftover:
        _unclaimed_points(leftover, shoots, rel, options, width, height, problems)

    classes, boxes, keypoints, occlusion = [], [], [], []
    for shoot in shoots:
        kpts = np.zeros((schema.NUM_KEYPOINTS, 3), np.float64)
        for name, point in shoot.points.items():
            kpts[schema.KEYPOINT_INDEX[name]] = (point.x, point.y, point.visibility)
        classes.append(schema.CLASS_IDS[shoot.class_name])
        boxes.append(shoot.box)
        keypoints.append(kpts)
        occlusion.append(shoot.occlusion)
    return Shoots.stack(classes, boxes, keypoints, occlusion)
