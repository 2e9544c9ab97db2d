"""Reading and writing images with clear errors, and the grey level used for lighting bins."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class ImageReadError(ValueError):
    """An image file that is missing or cannot be decoded; the message names the file."""


def decode_image(data: bytes, source: str) -> np.ndarray:
    """Encoded bytes -> (H, W, 3) uint8 BGR. Grey and 4-channel images become BGR."""
    array = np.frombuffer(data, np.uint8)
    image = cv2.imdecode(array, cv2.IMREAD_COLOR) if array.size else None
    if image is None:
        raise ImageReadError(f"{source}: not a readable image")
    return image


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as error:
        raise ImageReadError(f"{path}: cannot read ({error.strerror})") from None


def read_image(path: Path) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 BGR, or raise :class:`ImageReadError`."""
    return decode_image(_read_bytes(Path(path)), str(path))


JPEG_REDUCTIONS = {8: cv2.IMREAD_REDUCED_COLOR_8, 4: cv2.IMREAD_REDUCED_COLOR_4,
                   2: cv2.IMREAD_REDUCED_COLOR_2}
"""Scales at which libjpeg can decode a JPEG directly (its DCT scaling) -> OpenCV's flags."""


_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""JPEG start-of-frame markers (FF C0 to FF CF but DHT, JPG and DAC): the frame header."""


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) stored in a JPEG's frame header, read by walking its markers (nothing is
    decoded, whatever the size); None when not a JPEG or no frame header comes before the scan.
    """
    if not data.startswith(b"\xff\xd8"):
        return None
    pos = 2
    while pos + 9 <= len(data) and data[pos] == 0xFF:
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
        elif marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            pos += 2
        elif marker in _SOF_MARKERS:  # FF Cn, length, precision, height, width
            return int.from_bytes(data[pos + 7:pos + 9], "big"), int.from_bytes(
                data[pos + 5:pos + 7], "big")
        elif marker == 0xDA:  # start of scan: no frame header before it
            return None
        else:
            pos += 2 + int.from_bytes(data[pos + 2:pos + 4], "big")
    return None


def decode_image_at_least(data: bytes, source: str, side: int
                          ) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode an image whose long side need only be ``side`` pixels: a JPEG at least twice as
    large is decoded at 1/2, 1/4 or 1/8 of its size (libjpeg's DCT scaling, which averages
    blocks of pixels like an area resize, in a fraction of a full decode's time), keeping its
    long side >= ``side``; other images are decoded whole.

    Returns the (h, w, 3) uint8 BGR image and the (width, height) :func:`decode_image` would
    give (EXIF orientation applied, as OpenCV does). Raises :class:`ImageReadError` naming
    ``source`` like :func:`decode_image`.
    """
    size = jpeg_size(data)
    if size is not None:
        for factor, flag in JPEG_REDUCTIONS.items():
            if max(size) // factor >= side:
                image = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
                if image is None:
                    break
                stored = (-(-size[0] // factor), -(-size[1] // factor))  # libjpeg rounds up
                if (image.shape[1], image.shape[0]) != stored:  # turned by its EXIF tag
                    size = (size[1], size[0])
                return image, size
    image = decode_image(data, source)
    return image, (image.shape[1], image.shape[0])


def read_image_at_least(path: Path, side: int) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`decode_image_at_least` of a file; raises :class:`ImageReadError` naming it."""
    return decode_image_at_least(_read_bytes(Path(path)), str(path), side)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file."""
    height, width = read_image(path).shape[:2]
    return width, height


def encode_image(image: np.ndarray, suffix: str = ".jpg", jpeg_quality: int = 95) -> bytes:
    """Encode (H, W, 3) uint8 BGR, or (H, W) uint8/uint16 (e.g. a depth map in mm, as PNG), in
    the format ``suffix`` names. Raises ``OSError`` when OpenCV cannot encode it."""
    jpeg = suffix.lower() in (".jpg", ".jpeg")
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if jpeg else []
    ok, encoded = cv2.imencode(suffix, image, params)
    if not ok:
        raise OSError(f"cannot encode a {image.dtype} {image.shape} image as {suffix}")
    return encoded.tobytes()


def write_image(path: Path, image: np.ndarray, jpeg_quality: int = 95) -> None:
    """Write an image (see :func:`encode_image`); the format follows the file's suffix."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_image(image, path.suffix, jpeg_quality))


def mean_grey(image_bgr: np.ndarray) -> float:
    """Mean grey level (0-255) of a BGR image: the paper's lighting measure (section 3.4)."""
    return float(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).mean())
