"""Where images come from: files, folders, globs, video files and numpy arrays.

:func:`iter_frames` turns what a user passes into a stream of :class:`Frame` objects (the image
as (H, W, 3) uint8 BGR, its name, its frame index for videos). Sources that cannot be read are
yielded as frames with ``error`` set, so the caller can report every one of them.
"""

from __future__ import annotations

import glob
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from yolopc.data.formats import IMAGE_SUFFIXES
from yolopc.data.imageio import ImageReadError, read_image, read_image_at_least

VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg",
                                   ".wmv", ".webm")

Source = str | Path | np.ndarray


@dataclass
class Frame:
    """One image to predict on.

    name: file path, or ``array_<i>`` for the i-th array; path: the file it came from (``None`` for
    arrays); frame: index within a video, else ``None``; image: (H, W, 3) uint8 BGR, ``None``
    when ``error`` says why it could not be read; size: the source's own (width, height), which
    differs from the image's when a JPEG was decoded at a reduced scale (``None``: the image's).
    """

    name: str
    path: Path | None
    frame: int | None
    image: np.ndarray | None
    error: str | None = None
    size: tuple[int, int] | None = None


def expand_sources(sources: Iterable[Source]) -> list[Path | np.ndarray]:
    """Files (images or videos) and arrays, in order: folders give their image and video files
    sorted by name (leaving out depth maps, ``*_depth.png``, which ``yolopc synth`` writes
    beside its images), globs their matches. A path that does not exist and matches nothing raises
    ``FileNotFoundError`` naming it."""
    expanded: list[Path | np.ndarray] = []
    for source in sources:
        if isinstance(source, np.ndarray):
            expanded.append(source)
            continue
        path = Path(source)
        if path.is_dir():
            expanded.extend(sorted(
                p for p in path.iterdir() if p.is_file() and not p.stem.endswith("_depth")
                and p.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES))
        elif path.is_file():
            expanded.append(path)
        elif glob.has_magic(str(source)):
            matches = sorted(Path(p) for p in glob.glob(str(source), recursive=True))
            if not matches:
                raise FileNotFoundError(f"{source}: the pattern matches no file")
            expanded.extend(p for p in matches if p.is_file())
        else:
            raise FileNotFoundError(f"{source}: no such file or folder")
    return expanded


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_SUFFIXES


def count_frames(items: list[Path | np.ndarray]) -> int | None:
    """Frames the items hold (videos by their header), or ``None`` when a video cannot tell."""
    total = 0
    for item in items:
        if isinstance(item, Path) and is_video(item):
            capture = cv2.VideoCapture(str(item))
            frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            capture.release()
            if frames <= 0:
                return None
            total += frames
        else:
            total += 1
    return total


def _check_array(array: np.ndarray, name: str) -> np.ndarray:
    """An API array as (H, W, 3) uint8 BGR: grey (H, W) is expanded; other shapes raise."""
    if array.ndim == 2:
        array = cv2.cvtColor(array, cv2.COLOR_GRAY2BGR)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8:
        raise ValueError(f"{name}: expected an (H, W, 3) uint8 BGR array, got {array.dtype} "
                         f"{array.shape}")
    return array


MAX_FAILED_FRAMES = 5
"""Consecutive frames that fail to decode before a video is taken to end there."""


def read_video(path: Path) -> Iterator[Frame]:
    """Every frame of a video file, with its index. A frame that fails to decode in the
    middle (a damaged packet) is yielded as an error frame of its index and reading goes on;
    after :data:`MAX_FAILED_FRAMES` failures in a row the video is taken to end. One error frame
    when the file cannot be opened, and one after the last frame when the file ends more than a
    frame short of the count its header declares (a truncated file; containers may round the
    count by one)."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        yield Frame(str(path), path, None, None, f"{path}: cannot open the video")
        return
    declared = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    index = failed = decoded = 0  # next frame's index; failures in a row; frames read
    try:
        while True:
            ok, image = capture.read()
            if ok:
                for lost in range(index - failed, index):  # reported once decoding resumes
                    yield Frame(str(path), path, lost, None,
                                f"{path}: frame {lost} could not be decoded; skipped")
                yield Frame(str(path), path, index, image)
                index, failed, decoded = index + 1, 0, decoded + 1
                continue
            if index >= declared - 1 or failed >= MAX_FAILED_FRAMES:
                break
            index, failed = index + 1, failed + 1
    finally:
        capture.release()
    last = index - failed  # frames up to the last one decoded
    if decoded == 0:
        yield Frame(str(path), path, None, None, f"{path}: the video holds no readable frame")
    elif last < declared - 1:
        yield Frame(str(path), path, None, None,
                    f"{path}: read {last} of the {declared} frames its header declares "
                    "(truncated?)")


def iter_frames(sources: Iterable[Source], min_side: int | None = None) -> Iterator[Frame]:
    """Frames of every source in order (see :func:`expand_sources`).

    min_side: the long side the caller needs; JPEG files at least twice as large are then
    decoded at a reduced scale (:func:`~yolopc.data.imageio.read_image_at_least`), their
    ``size`` the file's own. None: every image at full size.
    """
    arrays = 0
    for item in expand_sources(sources):
        if isinstance(item, np.ndarray):
            name = f"array_{arrays}"
            arrays += 1
            yield Frame(name, None, None, _check_array(item, name))
        elif is_video(item):
            yield from read_video(item)
        else:
            try:
                if min_side is None:
                    yield Frame(str(item), item, None, read_image(item))
                else:
                    image, size = read_image_at_least(item, min_side)
                    yield Frame(str(item), item, None, image, size=size)
            except ImageReadError as error:
                yield Frame(str(item), item, None, None, str(error))
