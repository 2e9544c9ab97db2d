"""Training transforms on (image, shoots) pairs: letterbox, random affine, mosaic, HSV, flips.

Every geometric transform is one 3x3 matrix, applied to the pixels with OpenCV and to the labels
with :func:`warp_shoots`, so keypoints move exactly with the image.

Conventions:

- ``image``: (H, W, 3) uint8 BGR.
- ``shoots``: :class:`~yolopc.data.formats.Shoots` in pixels of that image.
- Coordinates are continuous pixels: (0, 0) is the top-left corner of the image and (W, H) its
  bottom-right corner; pixel ``(i, j)`` covers ``[i, i + 1) x [j, j + 1)``.
- An absent keypoint (visibility ``schema.ABSENT``) is all zeros before and after every transform.
- ``rng`` is a ``numpy.random.Generator``; transforms draw from nothing else.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots

PAD_VALUE = 114
"""Grey level of letterbox padding and of pixels an affine brings in from outside the image."""

MIN_BOX_SIZE = 2.0
"""A shoot whose box, after a transform, is at most this wide or high (pixels) is dropped."""
MIN_INSIDE_FRACTION = 0.25
"""A shoot that keeps less than this fraction of its box area inside the frame is dropped."""
MAX_ASPECT = 20.0
"""A shoot whose clipped box is thinner than 1:MAX_ASPECT is dropped."""


@dataclass
class AugmentConfig:
    """Online training augmentation; the defaults are the training defaults (YOLOv5's, but
    ``scale``: YOLOv5 and YOLOv7 zoom by 0.5-1.5). Probabilities are 0-1."""

    degrees: float = 0.0
    """Rotation drawn from [-degrees, +degrees]."""
    translate: float = 0.1
    """Shift drawn from [-translate, +translate] times the output size, per axis."""
    scale: float = 0.25
    """Zoom drawn from [1 - scale, 1 + scale]."""
    shear: float = 0.0
    """Shear drawn from [-shear, +shear] degrees, per axis."""
    flipud: float = 0.0
    """Probability of a vertical flip (tea shoots grow upwards: off by default)."""
    fliplr: float = 0.5
    """Probability of a horizontal flip."""
    mosaic: float = 1.0
    """Probability that a sample is a 4-image mosaic."""
    hsv_h: float = 0.015
    """Hue gain drawn from [1 - hsv_h, 1 + hsv_h]."""
    hsv_s: float = 0.7
    """Saturation gain drawn from [1 - hsv_s, 1 + hsv_s]."""
    hsv_v: float = 0.4
    """Value (brightness) gain drawn from [1 - hsv_v, 1 + hsv_v]."""

    @classmethod
    def off(cls) -> AugmentConfig:
        """Every augmentation switched off: samples equal the plain letterboxed ones."""
        return cls(**{f.name: 0.0 for f in fields(cls)})


class RatioPad(NamedTuple):
    """How :func:`letterbox` mapped an image: ``letterboxed = original * ratio + pad``."""

    ratio: tuple[float, float]
    """(x, y) scale from original to letterboxed pixels."""
    pad: tuple[float, float]
    """(left, top) padding in letterboxed pixels."""


# --- matrices and labels -------------------------------------------------------------------


def translation_matrix(tx: float, ty: float) -> np.ndarray:
    """(3, 3) matrix moving points by (tx, ty) pixels."""
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def scale_matrix(sx: float, sy: float) -> np.ndarray:
    """(3, 3) matrix scaling x by sx and y by sy about the origin."""
    return np.diag([float(sx), float(sy), 1.0])


def apply_matrix(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Points (..., 2) xy pixels moved by a (3, 3) affine matrix."""
    return points @ matrix[:2, :2].T + matrix[:2, 2]


def concat_shoots(parts: Sequence[Shoots]) -> Shoots:
    """The shoots of several label sets, one after another."""
    if not parts:
        return Shoots()
    return Shoots(
        np.concatenate([p.classes for p in parts]),
        np.concatenate([p.boxes for p in parts]),
        np.concatenate([p.keypoints for p in parts]),
        np.concatenate([p.occlusion for p in parts]),
    )


def warp_shoots(
    shoots: Shoots,
    matrix: np.ndarray,
    region: tuple[float, float, float, float],
    drop_cut: bool = False,
) -> Shoots:
    """Move shoots by a (3, 3) matrix and keep what lies in ``region`` (x1, y1, x2, y2) pixels.

    Boxes become the box around their 4 moved corners, clipped to the region. Keypoints move by
    the same matrix; one that lands outside the region becomes absent (0, 0, 0), the others keep
    their visibility. With ``drop_cut``, a shoot is dropped when its clipped box is at most
    ``MIN_BOX_SIZE`` pixels wide or high, keeps less than ``MIN_INSIDE_FRACTION`` of its area
    or is thinner than 1:``MAX_ASPECT``.
    """
    if not len(shoots):
        return Shoots()
    x1, y1, x2, y2 = shoots.boxes.T
    corners = np.stack([x1, y1, x2, y1, x2, y2, x1, y2], axis=-1).reshape(-1, 4, 2)
    moved = apply_matrix(corners, matrix)
    boxes = np.concatenate([moved.min(axis=1), moved.max(axis=1)], axis=1)
    left, top, right, bottom = region
    clipped = boxes.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(left, right)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(top, bottom)

    keypoints = shoots.keypoints.copy()
    keypoints[..., :2] = apply_matrix(keypoints[..., :2], matrix)
    x, y, visibility = keypoints[..., 0], keypoints[..., 1], keypoints[..., 2]
    inside = (x >= left) & (x <= right) & (y >= top) & (y <= bottom)
    keypoints[(visibility == schema.ABSENT) | ~inside] = 0.0

    warped = Shoots(shoots.classes.copy(), clipped, keypoints, shoots.occlusion.copy())
    if drop_cut:
        warped = warped.select(_survives_cut(boxes, clipped))
    return warped


def _survives_cut(boxes: np.ndarray, clipped: np.ndarray) -> np.ndarray:
    """(N,) bool: which (N, 4) boxes are still worth a label once clipped to the frame."""
    width, height = clipped[:, 2] - clipped[:, 0], clipped[:, 3] - clipped[:, 1]
    full_area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    aspect = np.maximum(width / (height + 1e-9), height / (width + 1e-9))
    return (
        (width > MIN_BOX_SIZE)
        & (height > MIN_BOX_SIZE)
        & (width * height >= MIN_INSIDE_FRACTION * full_area)
        & (aspect < MAX_ASPECT)
    )


def warp_image(
    image: np.ndarray, matrix: np.ndarray, size: tuple[int, int], border: int = PAD_VALUE
) -> np.ndarray:
    """Warp an image by a (3, 3) matrix into ``size`` (width, height); new pixels get ``border``.

    OpenCV addresses pixel centres, the labels pixel corners; the half-pixel shifts around
    ``matrix`` reconcile the two so that image and labels move alike.
    """
    centres = translation_matrix(-0.5, -0.5) @ matrix @ translation_matrix(0.5, 0.5)
    return cv2.warpAffine(
        image, centres[:2], size, flags=cv2.INTER_LINEAR, borderValue=(border,) * 3
    )


# --- letterbox -----------------------------------------------------------------------------


def resize_long_side(
    image: np.ndarray, shoots: Shoots, size: int
) -> tuple[np.ndarray, Shoots, tuple[float, float]]:
    """Resize so the longer side is ``size`` pixels, keeping the aspect ratio.

    Returns the image, its shoots and the (x, y) ratio of new to old pixels.
    """
    height, width = image.shape[:2]
    gain = size / max(height, width)
    new_width, new_height = max(1, round(width * gain)), max(1, round(height * gain))
    if (new_width, new_height) != (width, height):
        interpolation = cv2.INTER_AREA if gain < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (new_width, new_height), interpolation=interpolation)
    ratio = (new_width / width, new_height / height)
    shoots = warp_shoots(shoots, scale_matrix(*ratio), (0, 0, new_width, new_height))
    return image, shoots, ratio


def pad_to_square(
    image: np.ndarray, shoots: Shoots, size: int
) -> tuple[np.ndarray, Shoots, tuple[float, float]]:
    """Centre an image of at most ``size`` pixels a side on a grey ``size`` x ``size`` canvas.

    Returns the canvas, its shoots and the (left, top) padding in pixels.
    """
    height, width = image.shape[:2]
    if height > size or width > size:
        raise ValueError(f"image of {width}x{height} does not fit a {size}x{size} square")
    left, top = (size - width) // 2, (size - height) // 2
    canvas = np.full((size, size, 3), PAD_VALUE, np.uint8)
    canvas[top : top + height, left : left + width] = image
    shoots = warp_shoots(shoots, translation_matrix(left, top), (0, 0, size, size))
    return canvas, shoots, (float(left), float(top))


def letterbox(image: np.ndarray, shoots: Shoots, size: int) -> tuple[np.ndarray, Shoots, RatioPad]:
    """Fit an image into a ``size`` x ``size`` square: resize keeping aspect, pad with grey.

    Returns the square image, its shoots and the :class:`RatioPad` that maps back.
    """
    image, shoots, ratio = resize_long_side(image, shoots, size)
    image, shoots, pad = pad_to_square(image, shoots, size)
    return image, shoots, RatioPad(ratio, pad)


def letterbox_to_original(points: np.ndarray, ratio_pad: RatioPad) -> np.ndarray:
    """Points (..., 2) xy in letterboxed pixels -> the same points in the original image.

    Boxes (N, 4) xyxy map as their two corners: ``letterbox_to_original(b.reshape(-1, 2, 2), rp)``.
    """
    return (np.asarray(points, np.float64) - ratio_pad.pad) / ratio_pad.ratio


# --- random affine and mosaic --------------------------------------------------------------


def random_affine_matrix(
    rng: np.random.Generator,
    in_size: tuple[int, int],
    out_size: tuple[int, int],
    degrees: float = 0.0,
    translate: float = 0.0,
    scale: float = 0.0,
    shear: float = 0.0,
) -> np.ndarray:
    """A (3, 3) matrix from ``in_size`` to ``out_size`` (width, height) pixels, as YOLOv5 draws it.

    The input's centre goes to the origin, is rotated and scaled, sheared, then moved to the
    output's centre plus a random shift. With every range 0 and equal sizes it is the identity.
    """
    centre = translation_matrix(-in_size[0] / 2, -in_size[1] / 2)
    angle = np.deg2rad(rng.uniform(-degrees, degrees))
    gain = rng.uniform(1 - scale, 1 + scale)
    cos, sin = gain * np.cos(angle), gain * np.sin(angle)
    rotate = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])
    skew = np.eye(3)
    skew[0, 1] = np.tan(np.deg2rad(rng.uniform(-shear, shear)))
    skew[1, 0] = np.tan(np.deg2rad(rng.uniform(-shear, shear)))
    move = translation_matrix(
        rng.uniform(0.5 - translate, 0.5 + translate) * out_size[0],
        rng.uniform(0.5 - translate, 0.5 + translate) * out_size[1],
    )
    return move @ skew @ rotate @ centre


def warp_affine(
    image: np.ndarray, shoots: Shoots, matrix: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, Shoots]:
    """Apply a (3, 3) matrix to an image and its shoots, output ``size`` (width, height).

    Shoots cut down too far by the frame are dropped (see :func:`warp_shoots`).
    """
    if size == (image.shape[1], image.shape[0]) and np.allclose(matrix, np.eye(3)):
        return image, shoots
    image = warp_image(image, matrix, size)
    return image, warp_shoots(shoots, matrix, (0, 0, size[0], size[1]), drop_cut=True)


def random_affine(
    image: np.ndarray,
    shoots: Shoots,
    rng: np.random.Generator,
    degrees: float = 0.0,
    translate: float = 0.0,
    scale: float = 0.0,
    shear: float = 0.0,
    out_size: int | None = None,
) -> tuple[np.ndarray, Shoots, np.ndarray]:
    """Random rotation, scale, shear and shift as one matrix (ranges as in :class:`AugmentConfig`).

    The output is ``out_size`` x ``out_size`` pixels, or the input's size when None.
    Returns the image, its shoots and the (3, 3) matrix from input to output pixels.
    """
    in_size = (image.shape[1], image.shape[0])
    size = in_size if out_size is None else (out_size, out_size)
    matrix = random_affine_matrix(rng, in_size, size, degrees, translate, scale, shear)
    image, shoots = warp_affine(image, shoots, matrix, size)
    return image, shoots, matrix


def mosaic(
    tiles: Sequence[tuple[np.ndarray, Shoots]],
    size: int,
    rng: np.random.Generator,
    degrees: float = 0.0,
    translate: float = 0.0,
    scale: float = 0.0,
    shear: float = 0.0,
) -> tuple[np.ndarray, Shoots]:
    """Four (image, shoots) tiles as one ``size`` x ``size`` sample, as YOLOv5/YOLOv7 build it.

    The tiles (longer side ``size``, as :func:`resize_long_side` makes them) meet at a random
    centre of a 2 ``size`` canvas: top-left, top-right, bottom-left, bottom-right. Each tile's
    shoots are cut to the part of the tile that shows; a random affine then crops the canvas
    back to ``size``.
    """
    if len(tiles) != 4:
        raise ValueError(f"mosaic needs 4 tiles, got {len(tiles)}")
    side = 2 * size
    canvas = np.full((side, side, 3), PAD_VALUE, np.uint8)
    centre_x, centre_y = (int(rng.uniform(size / 2, 3 * size / 2)) for _ in range(2))
    placed = []
    for corner, (image, shoots) in enumerate(tiles):
        height, width = image.shape[:2]
        left = centre_x - width if corner in (0, 2) else centre_x
        top = centre_y - height if corner in (0, 1) else centre_y
        x1, y1 = max(left, 0), max(top, 0)
        x2, y2 = min(left + width, side), min(top + height, side)
        canvas[y1:y2, x1:x2] = image[y1 - top : y2 - top, x1 - left : x2 - left]
        move = translation_matrix(left, top)
        placed.append(warp_shoots(shoots, move, (x1, y1, x2, y2), drop_cut=True))
    image, shoots, _ = random_affine(
        canvas, concat_shoots(placed), rng, degrees, translate, scale, shear, out_size=size
    )
    return image, shoots


# --- photometric and flips -----------------------------------------------------------------


def hsv_augment(
    image: np.ndarray,
    rng: np.random.Generator,
    hue: float = 0.0,
    saturation: float = 0.0,
    value: float = 0.0,
) -> np.ndarray:
    """Random gains in [1 - g, 1 + g] on hue, saturation and value (YOLOv5's colour jitter).

    Hue wraps around OpenCV's 0-179 circle; saturation and value saturate at 0 and 255.
    With all gains 0 the input image is returned as is.
    """
    if not (hue or saturation or value):
        return image
    gains = rng.uniform(-1, 1, 3) * (hue, saturation, value) + 1
    h, s, v = cv2.split(cv2.cvtColor(image, cv2.COLOR_BGR2HSV))
    levels = np.arange(256, dtype=np.float64)
    lut_h = ((levels * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(levels * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(levels * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(h, lut_h), cv2.LUT(s, lut_s), cv2.LUT(v, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def horizontal_flip(image: np.ndarray, shoots: Shoots) -> tuple[np.ndarray, Shoots]:
    """Mirror left-right: x -> W - x; keypoint slots reordered by ``schema.FLIP_IDX``."""
    height, width = image.shape[:2]
    mirror = np.array([[-1.0, 0.0, width], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    flipped = warp_shoots(shoots, mirror, (0, 0, width, height))
    flipped.keypoints = flipped.keypoints[:, list(schema.FLIP_IDX)]
    return cv2.flip(image, 1), flipped


def vertical_flip(image: np.ndarray, shoots: Shoots) -> tuple[np.ndarray, Shoots]:
    """Mirror top-bottom: y -> H - y. No keypoint slot changes meaning."""
    height, width = image.shape[:2]
    mirror = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, height], [0.0, 0.0, 1.0]])
    return cv2.flip(image, 0), warp_shoots(shoots, mirror, (0, 0, width, height))
