"""Depth maps and camera intrinsics beside a set of images, for 3D picking points.

A depth map is a 16-bit PNG in millimetres or a ``.npy`` array of the image's own size, named
after its image (:func:`find_depth`); the camera is a JSON object with the pinhole intrinsics
``fx``, ``fy``, ``cx``, ``cy`` in pixels (:func:`read_camera`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from yolopc.data.imageio import read_depth_map
from yolopc.pose.depth import check_intrinsics


def read_depth(path: Path, image_size: tuple[int, int]) -> np.ndarray:
    """A depth map (16-bit PNG in mm, or ``.npy``) whose (width, height) must be ``image_size``."""
    depth = read_depth_map(path)
    if (depth.shape[1], depth.shape[0]) != tuple(image_size):
        raise ValueError(f"{path}: depth map is {depth.shape[1]}x{depth.shape[0]} but its image "
                         f"is {image_size[0]}x{image_size[1]}")
    return depth


def find_depth(depth_dir: Path, image_path: Path) -> Path | None:
    """The depth map of an image in ``depth_dir``: ``NAME_depth.png``, ``NAME_depth.npy``,
    ``NAME.png`` or ``NAME.npy`` (``yolopc synth`` writes ``NAME_depth.png``)."""
    stem = image_path.stem
    for name in (f"{stem}_depth.png", f"{stem}_depth.npy", f"{stem}.png", f"{stem}.npy"):
        candidate = depth_dir / name
        if candidate.is_file() and candidate != image_path:
            return candidate
    return None


def read_camera(path: str | Path) -> dict[str, Any]:
    """Pinhole intrinsics from a JSON file with ``fx``, ``fy``, ``cx``, ``cy`` (pixels), checked
    (:func:`~yolopc.pose.depth.check_intrinsics`); ``ValueError`` naming the file."""
    path = Path(path)
    try:
        camera = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: cannot read camera intrinsics ({error})") from None
    except RecursionError:
        raise ValueError(f"{path}: cannot read camera intrinsics (nested too deeply)") from None
    if not isinstance(camera, dict):
        raise ValueError(f"{path}: expected a JSON object with fx, fy, cx, cy")
    try:
        check_intrinsics(camera)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return camera


@dataclass(frozen=True)
class DepthMaps:
    """The folder of a split's depth maps and the intrinsics of the camera that took them
    (``fx``, ``fy``, ``cx``, ``cy`` pixels, optionally ``width``, ``height``, ``depth_unit``)."""

    folder: Path
    camera: dict[str, Any]

    def read(self, image_path: str | Path, size: tuple[int, int]) -> np.ndarray | None:
        """The (H, W) depth map of the image at ``image_path`` (found as
        :func:`find_depth` finds it), None when it has none.
        ``size``: the image's (width, height); a map of another size is a ValueError that names
        its file."""
        found = find_depth(self.folder, Path(image_path))
        return None if found is None else read_depth(found, size)
