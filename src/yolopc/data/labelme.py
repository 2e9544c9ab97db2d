"""Reading one Labelme file into shoots: image resolution, shape checks, grouping of points.

Real Labelme files are messy. Every shape this module cannot use is reported as a
:class:`Problem` naming the file and the shape; the valid shapes of a partly broken file are kept.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PureWindowsPath
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.data.formats import IMAGE_SUFFIXES, Shoots
from yolopc.data.imageio import ImageReadError, ImageTooLargeError, decode_image, read_image
from yolopc.data.labels import LabelResolver

# Problem kinds: the machine-readable names that manifest.json and the summary table use.
UNREADABLE_JSON = "unreadable_json"
NOT_LABELME = "not_labelme"
MISSING_IMAGE = "missing_image"
SIZE_MISMATCH = "size_mismatch"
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
class LabelmeFile:
    """A parsed Labelme file. ``image_from`` is ``"file"`` or ``"imageData"``."""

    json_path: Path
    name: str
    width: int = 0
    height: int = 0
    image_from: str | None = None
    image_path: Path | None = None
    image_suffix: str = ".jpg"
    declared_image: str | None = None
    mean_grey: float = 0.0
    shoots: Shoots = field(default_factory=Shoots)
    problems: list[Problem] = field(default_factory=list)

    @property
    def usable(self) -> bool:
        return self.image_from is not None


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


def _image_data(record: dict[str, Any]) -> bytes | None:
    data = record.get("imageData")
    if not data:
        return None
    try:
        return base64.b64decode(data, validate=False)
    except (binascii.Error, ValueError, TypeError):
        return None


def _suffix_of(data: bytes) -> str:
    return ".png" if data[:8] == b"\x89PNG\r\n\x1a\n" else ".jpg"


def _image_candidates(json_path: Path, declared: str | None) -> list[Path]:
    """Image files that may belong to the JSON: next to it with its stem, then ``imagePath``."""
    folder = json_path.parent
    candidates = [json_path.with_suffix(s) for s in IMAGE_SUFFIXES]
    candidates += [json_path.with_suffix(s.upper()) for s in IMAGE_SUFFIXES]
    if declared:
        as_posix = PureWindowsPath(declared).as_posix() if "\\" in declared else declared
        declared_path = Path(as_posix)
        if not declared_path.is_absolute() and not PureWindowsPath(declared).drive:
            candidates.append(Path(os.path.normpath(folder / declared_path)))
        elif declared_path.is_absolute():  # a photo elsewhere on this machine
            candidates.append(declared_path)
        candidates.append(folder / declared_path.name)
    seen, unique = set(), []
    for path in candidates:
        if path not in seen:
            seen.add(path)
            unique.append(path)
    return [p for p in unique if p.is_file()]


def _resolve_image(record: dict[str, Any], parsed: LabelmeFile, rel: str) -> np.ndarray | None:
    """Pick the image of the file and check its size against the declared one."""
    declared = record.get("imagePath")
    parsed.declared_image = declared
    declared_size = (record.get("imageWidth"), record.get("imageHeight"))
    file_image, file_path = None, None
    too_large: list[str] = []  # why an image that is there was refused
    for path in _image_candidates(parsed.json_path, declared):
        try:
            file_image, file_path = read_image(path), path
            break
        except ImageTooLargeError as error:
            too_large.append(str(error))
        except ImageReadError:
            continue
    data = _image_data(record)
    data_image = None
    if data is not None:
        try:
            data_image = decode_image(data, "imageData")
        except ImageTooLargeError as error:
            too_large.append(str(error))
        except ImageReadError:
            data_image = None

    def size(image: np.ndarray) -> str:
        return f"{image.shape[1]}x{image.shape[0]}"

    has_declared = all(isinstance(v, int) for v in declared_size)
    wanted = f"{declared_size[0]}x{declared_size[1]}"
    file_ok = file_image is not None and (not has_declared or size(file_image) == wanted)
    data_ok = data_image is not None and (not has_declared or size(data_image) == wanted)
    note = None
    if file_image is not None and (file_ok or not data_ok):
        chosen, parsed.image_from, parsed.image_path = file_image, "file", file_path
        if data_image is not None and file_ok:
            if not data_ok:
                note = (f"the embedded imageData is {size(data_image)}, not {wanted} as "
                        f"declared; the image file {file_path.name} matches and is used")
        elif not file_ok:
            note = (f"the image {file_path.name} is {size(file_image)} but the file declares "
                    f"{wanted}; the real image is used")
    elif data_image is not None:
        chosen, parsed.image_from = data_image, "imageData"
        if file_image is not None:
            note = (f"the image file {file_path.name} is {size(file_image)}, not {wanted} as "
                    "declared; the embedded imageData matches and is used")
        elif not data_ok:
            note = (f"the embedded imageData is {size(data_image)} but the file declares "
                    f"{wanted}; the real image is used")
    else:
        where = f"imagePath {declared!r}" if declared else "no imagePath"
        why = f" ({'; '.join(too_large)})" if too_large else ""
        parsed.problems.append(Problem(
            rel, "image", MISSING_IMAGE,
            f"no readable image next to the file, at {where}, or in imageData{why}; "
            "all shapes skipped"))
        return None
    if note:
        parsed.problems.append(Problem(rel, "image", SIZE_MISMATCH, note, "kept"))
    height, width = chosen.shape[:2]
    parsed.width, parsed.height = width, height
    if parsed.image_from == "imageData":
        parsed.image_suffix = _suffix_of(data)
    else:
        parsed.image_suffix = file_path.suffix.lower()
    return chosen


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


def _shapes_to_shoots(record: dict[str, Any], parsed: LabelmeFile, rel: str,
                      resolver: LabelResolver, options: GroupingOptions) -> None:
    problems = parsed.problems
    width, height = parsed.width, parsed.height
    shoots: list[_Shoot] = []
    points: list[_Point] = []
    for index, shape in enumerate(record.get("shapes") or []):
        if not isinstance(shape, dict):
            problems.append(Problem(rel, f"shape #{index}", BAD_SHAPE, "not a shape object"))
            continue
        where = _describe(index, shape)
        label = resolver.resolve(str(shape.get("label", "")))
        shape_type = shape.get("shape_type") or "polygon"
        coords = _points_of(shape)
        if label.kind == "unknown":
            problems.append(Problem(rel, where, UNKNOWN_LABEL,
                                    f"unknown label {label.name!r} (use --map FROM=TO)"))
        elif coords is None:
            problems.append(Problem(rel, where, BAD_SHAPE, "no valid coordinates"))
        elif label.kind == "class":
            if shape_type != "rectangle":
                problems.append(Problem(rel, where, NON_RECTANGLE_BOX,
                                        f"{label.name} drawn as a {shape_type}; boxes must be "
                                        "rectangles"))
                continue
            x1, y1 = np.clip(coords.min(axis=0), 0, (width, height))
            x2, y2 = np.clip(coords.max(axis=0), 0, (width, height))
            if x2 - x1 < 1 or y2 - y1 < 1:
                extent = coords.max(axis=0) - coords.min(axis=0)
                kind, why = ((BAD_SHAPE, "box has no area") if (extent < 1).any()
                             else (OUTSIDE_IMAGE, "box lies outside the image"))
                problems.append(Problem(rel, where, kind, why))
                continue
            occlusion = _occlusion_of(shape.get("description"), rel, where, problems)
            shoots.append(_Shoot(label.name, [float(x1), float(y1), float(x2), float(y2)],
                                 occlusion, shape.get("group_id"), where))
        else:
            if shape_type != "point":
                problems.append(Problem(rel, where, BAD_SHAPE,
                                        f"keypoint {label.name} drawn as a {shape_type}; "
                                        "keypoints must be points"))
                continue
            x, y = (float(v) for v in coords[0])
            if not (0 <= x <= width and 0 <= y <= height):
                problems.append(Problem(rel, where, OUTSIDE_IMAGE,
                                        f"point ({x:.1f}, {y:.1f}) lies outside the "
                                        f"{width}x{height} image"))
                continue
            visibility = schema.OCCLUDED if _is_occluded(shape.get("flags")) else schema.VISIBLE
            points.append(_Point(where, label.name, x, y, visibility, shape.get("group_id")))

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

    if leftover and options.box_from == "keypoints":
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
    elif leftover:
        for point in leftover:
            if not shoots:
                problems.append(Problem(rel, point.where, POINTS_WITHOUT_BOX,
                                        "the file has points but no box; use --box-from "
                                        "keypoints to make boxes from them"))
            else:
                problems.append(Problem(rel, point.where, POINT_OUTSIDE_BOXES,
                                        f"point ({point.x:.1f}, {point.y:.1f}) lies in no box"))

    classes, boxes, keypoints, occlusion = [], [], [], []
    for shoot in shoots:
        kpts = np.zeros((schema.NUM_KEYPOINTS, 3), np.float64)
        for name, point in shoot.points.items():
            kpts[schema.KEYPOINT_INDEX[name]] = (point.x, point.y, point.visibility)
        classes.append(schema.CLASS_IDS[shoot.class_name])
        boxes.append(shoot.box)
        keypoints.append(kpts)
        occlusion.append(shoot.occlusion)
    parsed.shoots = Shoots.stack(classes, boxes, keypoints, occlusion)


def read_labelme(json_path: Path, root: Path, resolver: LabelResolver | None = None,
                 options: GroupingOptions | None = None) -> tuple[LabelmeFile, np.ndarray | None]:
    """Parse one Labelme file. Returns the parsed file and its image ((H, W, 3) BGR, or None).

    Never raises for bad content: problems are recorded in ``LabelmeFile.problems``.
    """
    resolver = resolver or LabelResolver()
    options = options or GroupingOptions()
    json_path = Path(json_path)
    rel = json_path.relative_to(root).as_posix() if json_path.is_relative_to(root) \
        else str(json_path)
    parsed = LabelmeFile(json_path=json_path, name=rel)
    try:
        record = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        parsed.problems.append(Problem(rel, "file", UNREADABLE_JSON, f"cannot read JSON: {error}"))
        return parsed, None
    except RecursionError:
        parsed.problems.append(Problem(rel, "file", UNREADABLE_JSON,
                                       "cannot read JSON: nested too deeply"))
        return parsed, None
    if not isinstance(record, dict) or not isinstance(record.get("shapes"), list):
        parsed.problems.append(Problem(rel, "file", NOT_LABELME,
                                       "not a Labelme file (no 'shapes' list)"))
        return parsed, None
    image = _resolve_image(record, parsed, rel)
    if image is None:
        return parsed, None
    _shapes_to_shoots(record, parsed, rel, resolver, options)
    return parsed, image
