"""Reading one Labelme file into shoots: the JSON, its image (file or ``imageData``), and
the shapes (:mod:`yolopc.data.labelme_shapes`).

Real Labelme files are messy. Every shape this module cannot use is reported as a
:class:`Problem` naming the file and the shape; the valid shapes of a partly broken file are kept.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
from dataclasses import dataclass, field
from pathlib import Path, PureWindowsPath
from typing import Any

import numpy as np

from yolopc.data.formats import IMAGE_SUFFIXES, Shoots
from yolopc.data.imageio import ImageReadError, ImageTooLargeError, decode_image, read_image
from yolopc.data.labelme_shapes import GroupingOptions, Problem, shapes_to_shoots
from yolopc.data.labels import LabelResolver

# Problem kinds: the machine-readable names that manifest.json and the summary table use.
UNREADABLE_JSON = "unreadable_json"
NOT_LABELME = "not_labelme"
MISSING_IMAGE = "missing_image"
SIZE_MISMATCH = "size_mismatch"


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
    parsed.shoots = shapes_to_shoots(record, parsed.width, parsed.height, rel, resolver,
                                     options, parsed.problems)
    return parsed, image
