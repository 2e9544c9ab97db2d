"""Reading and writing images with clear errors, and the grey level used for lighting bins.

Every decode first reads the size the file's header declares and refuses an image over
``MAX_PIXELS`` before any pixel is decoded: a 1 KB file can declare 20000 x 20000 pixels (a
run-length BMP, a PNG of one colour, a forged JPEG header), and decoding it would take gigabytes.
JPEG, PNG and BMP headers are read here; every other format through Pillow's header parsers,
which read no pixel data. A format whose size cannot be read that way is refused as unreadable.
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

MAX_PIXELS = 50_000_000
"""The most pixels (width x height) an image or depth map may hold: a 8000 x 6000 photo fits;
decoded to BGR it takes 150 MB."""


class ImageReadError(ValueError):
    """An image file that is missing or cannot be decoded; the message names the file."""


class ImageTooLargeError(ImageReadError):
    """An image whose header declares more than the allowed pixels; nothing was decoded."""


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) an encoded image's header declares, read without decoding its pixels;
    None when the bytes are no image format that can be read that way."""
    size, _ = _declared(data)
    return size


def _declared(data: bytes) -> tuple[tuple[int, int] | None, int | None]:
    """(size, pixels): the header's (width, height), or None and the pixel count alone when
    Pillow refuses an image too large to say more (its decompression-bomb check)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")), None
    if data[:2] == b"BM" and len(data) >= 26 and int.from_bytes(data[14:18], "little") >= 40:
        width = int.from_bytes(data[18:22], "little", signed=True)
        height = int.from_bytes(data[22:26], "little", signed=True)  # < 0: stored top down
        return (abs(width), abs(height)), None
    size = jpeg_size(data)
    if size is not None:
        return size, None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as image:
                return image.size, None
    except Image.DecompressionBombError as error:
        found = re.search(r"\((\d+) pixels\)", str(error))
        return None, int(found.group(1)) if found else 2 * Image.MAX_IMAGE_PIXELS + 1
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError, RecursionError):
        return None, None
    except Exception:  # e.g. a library that patched Image.open (Ultralytics does) failing
        return None, None


def check_size(data: bytes, source: str, max_pixels: int = MAX_PIXELS) -> tuple[int, int]:
    """The (width, height) :func:`header_size` reads, or :class:`ImageReadError` naming
    ``source``: :class:`ImageTooLargeError` when over ``max_pixels``."""
    size, pixels = _declared(data)
    if size is not None:
        pixels = size[0] * size[1]
    elif pixels is None:
        raise ImageReadError(f"{source}: not a readable image (or a format whose size cannot be "
                             "read before decoding; save it as JPEG or PNG)")
    if pixels > max_pixels or size is None:  # None: over Pillow's own limit, whatever ours
        shown = f"{size[0]}x{size[1]} = {pixels}" if size is not None else f"{pixels}"
        raise ImageTooLargeError(f"{source}: the image declares {shown} pixels, over the limit "
                                 f"of {max_pixels}; it was not decoded")
    return size


def decode_image(data: bytes, source: str, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Encoded bytes -> (H, W, 3) uint8 BGR. Grey and 4-channel images become BGR. Raises
    :class:`ImageReadError` naming ``source`` (:class:`ImageTooLargeError` over ``max_pixels``,
    checked from the header before decoding)."""
    check_size(data, source, max_pixels)
    return _decode_colour(data, source)


def _decode_colour(data: bytes, source: str) -> np.ndarray:
    """:func:`decode_image` after its size check."""
    image = _imdecode(data, cv2.IMREAD_COLOR)
    if image is None:
        raise ImageReadError(f"{source}: not a readable image")
    return image


def decode_unchanged(data: bytes, source: str, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Encoded bytes -> the stored array, any depth and channels (a 16-bit depth map stays
    uint16), with the size check of :func:`decode_image`."""
    check_size(data, source, max_pixels)
    image = _imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise ImageReadError(f"{source}: not a readable image")
    return image


def _imdecode(data: bytes, flags: int) -> np.ndarray | None:
    array = np.frombuffer(data, np.uint8)
    if not array.size:
        return None
    try:
        return cv2.imdecode(array, flags)
    except cv2.error:
        return None


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as error:
        raise ImageReadError(f"{path}: cannot read ({error.strerror})") from None


def read_image(path: Path, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 BGR, or raise :class:`ImageReadError`."""
    return decode_image(_read_bytes(Path(path)), str(path), max_pixels)


def read_depth_map(path: Path, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """A depth map as stored: a 16-bit PNG (mm) or a ``.npy`` array, (H, W). Raises
    :class:`ImageReadError` naming the file when it is unreadable, not 2-D or over
    ``max_pixels`` (a ``.npy`` file's shape is read from its header, before any data)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            mapped = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as error:
            raise ImageReadError(f"{path}: not a readable .npy depth map ({error})") from None
        if mapped.ndim == 2 and mapped.size > max_pixels:
            raise ImageTooLargeError(f"{path}: the depth map declares {mapped.shape[1]}x"
                                     f"{mapped.shape[0]} pixels, over the limit of {max_pixels}")
        depth = np.array(mapped)
    else:
        depth = decode_unchanged(_read_bytes(path), str(path), max_pixels)
    if depth.ndim != 2:
        raise ImageReadError(f"{path}: not a single-channel depth map")
    return depth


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


def decode_image_at_least(data: bytes, source: str, side: int, max_pixels: int = MAX_PIXELS
                          ) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode an image whose long side need only be ``side`` pixels: a JPEG at least twice as
    large is decoded at 1/2, 1/4 or 1/8 of its size (libjpeg's DCT scaling, which averages
    blocks of pixels like an area resize, in a fraction of a full decode's time), keeping its
    long side >= ``side``; other images are decoded whole.

    Returns the (h, w, 3) uint8 BGR image and the (width, height) :func:`decode_image` would
    give (EXIF orientation applied, as OpenCV does). Raises :class:`ImageReadError` naming
    ``source`` like :func:`decode_image`.
    """
    size = check_size(data, source, max_pixels)
    if jpeg_size(data) is not None:
        for factor, flag in JPEG_REDUCTIONS.items():
            if max(size) // factor >= side:
                image = _imdecode(data, flag)
                if image is None:
                    break
                stored = (-(-size[0] // factor), -(-size[1] // factor))  # libjpeg rounds up
                if (image.shape[1], image.shape[0]) != stored:  # turned by its EXIF tag
                    size = (size[1], size[0])
                return image, size
    image = _decode_colour(data, source)  # its size was checked above
    return image, (image.shape[1], image.shape[0])


def read_image_at_least(path: Path, side: int, max_pixels: int = MAX_PIXELS
                        ) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`decode_image_at_least` of a file; raises :class:`ImageReadError` naming it."""
    return decode_image_at_least(_read_bytes(Path(path)), str(path), side, max_pixels)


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
