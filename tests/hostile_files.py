"""Small crafted files that a careless or hostile user may hand to yolopc, for the hostile-input
tests: each is a few KB on disk and claims far more than it holds."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np

BOMB_SIDE = 20000
"""Every bomb declares BOMB_SIDE x BOMB_SIDE pixels: 1.2 GB once decoded to BGR."""


def rle8_bmp(width: int = BOMB_SIDE, height: int = BOMB_SIDE) -> bytes:
    """A run-length encoded 8-bit BMP (about 1 KB) whose header declares ``width x height``:
    its whole pixel stream is the end-of-bitmap code, so a decoder fills the image with 0."""
    palette = b"".join(bytes((i, i, i, 0)) for i in range(256))
    pixels = b"\x00\x01"  # end of bitmap
    offset = 14 + 40 + len(palette)
    info = b"".join((
        (40).to_bytes(4, "little"), width.to_bytes(4, "little", signed=True),
        height.to_bytes(4, "little", signed=True), (1).to_bytes(2, "little"),
        (8).to_bytes(2, "little"), (1).to_bytes(4, "little"),  # BI_RLE8
        len(pixels).to_bytes(4, "little"), (2835).to_bytes(4, "little") * 2,
        (256).to_bytes(4, "little"), (0).to_bytes(4, "little")))
    header = b"BM" + (offset + len(pixels)).to_bytes(4, "little") + bytes(4) + \
        offset.to_bytes(4, "little")
    return header + info + palette + pixels


def forged_jpeg(width: int = BOMB_SIDE, height: int = BOMB_SIDE) -> bytes:
    """A real 16 x 16 JPEG whose frame header claims ``width x height``."""
    ok, encoded = cv2.imencode(".jpg", np.full((16, 16, 3), 120, np.uint8))
    data = bytearray(encoded.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5:sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


def deep_json(levels: int = 100_000) -> str:
    """JSON nested ``levels`` deep: Python's parser gives up with a RecursionError."""
    return "[" * levels + "]" * levels


def labelme_record(image_name: str, image: bytes | None = None, width: int = 64,
                   height: int = 48) -> dict:
    """A Labelme file with one Bud1 (box and four points), the image embedded when given."""
    def point(label: str, x: float, y: float) -> dict:
        return {"label": label, "points": [[x, y]], "group_id": 1, "shape_type": "point",
                "flags": {}, "description": ""}

    shapes = [{"label": "Bud1", "points": [[10, 5], [40, 45]], "group_id": 1,
               "shape_type": "rectangle", "flags": {}, "description": ""},
              point("Bud_top", 25, 8), point("First leaf_top", 35, 20),
              point("First leaf_bottom", 25, 28), point("Picking point", 25, 42)]
    return {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": image_name,
            "imageData": base64.b64encode(image).decode() if image is not None else None,
            "imageHeight": height, "imageWidth": width}


def write_labelme_pair(folder: Path, stem: str, seed: int = 0) -> Path:
    """``folder/stem.json`` and its 64 x 48 ``stem.jpg``: a valid file to convert."""
    folder.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(30, 200, (48, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(folder / f"{stem}.jpg"), image)
    path = folder / f"{stem}.json"
    path.write_text(json.dumps(labelme_record(f"{stem}.jpg")))
    return path


def files_under(root: Path) -> set[Path]:
    """Every file below ``root``, to check that a command wrote nowhere else."""
    return {p for p in Path(root).rglob("*") if p.is_file() or p.is_symlink()}
