"""On-disk formats of a converted dataset: YOLO-pose label rows, COCO keypoints, dataset.yaml.

Shapes and units used throughout ``yolopc.data``:

- ``classes``: (N,) int64 class ids (``schema.CLASS_NAMES``)
- ``boxes``: (N, 4) float64 xyxy pixels
- ``keypoints``: (N, 6, 3) float64 ``(x, y, visibility)``, pixels; absent slots are all zero
- ``occlusion``: (N,) float64 fraction of the shoot hidden, NaN when unknown
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from yolopc import schema

SPLITS: tuple[str, ...] = ("train", "val", "test")
IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


@dataclass
class Shoots:
    """The labelled shoots of one image (see the module docstring for shapes)."""

    classes: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float64))
    keypoints: np.ndarray = field(
        default_factory=lambda: np.zeros((0, schema.NUM_KEYPOINTS, 3), np.float64)
    )
    occlusion: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.float64))

    def __len__(self) -> int:
        return len(self.classes)

    @classmethod
    def stack(
        cls,
        classes: list[int],
        boxes: list[list[float]],
        keypoints: list[np.ndarray],
        occlusion: list[float | None],
    ) -> Shoots:
        """Build from per-shoot lists; ``None`` occlusion becomes NaN."""
        if not classes:
            return cls()
        return cls(
            classes=np.asarray(classes, np.int64),
            boxes=np.asarray(boxes, np.float64).reshape(-1, 4),
            keypoints=np.asarray(keypoints, np.float64).reshape(-1, schema.NUM_KEYPOINTS, 3),
            occlusion=np.asarray(
                [np.nan if o is None else float(o) for o in occlusion], np.float64
            ),
        )

    def select(self, keep: np.ndarray) -> Shoots:
        """The shoots where the boolean or index array ``keep`` says so."""
        return Shoots(
            self.classes[keep], self.boxes[keep], self.keypoints[keep], self.occlusion[keep]
        )


# --- YOLO-pose rows ------------------------------------------------------------


def format_yolo_rows(shoots: Shoots, width: int, height: int) -> str:
    """YOLO-pose text: one row per shoot, ``cls cx cy w h (x y v) x 6``, normalised to [0, 1]."""
    lines = []
    for cls, box, kpts in zip(shoots.classes, shoots.boxes, shoots.keypoints):
        x1, y1, x2, y2 = box
        values = [
            (x1 + x2) / 2 / width,
            (y1 + y2) / 2 / height,
            (x2 - x1) / width,
            (y2 - y1) / height,
        ]
        row = [str(int(cls))] + [f"{v:.6f}" for v in values]
        for x, y, v in kpts:
            if v == schema.ABSENT:
                row += ["0.000000", "0.000000", "0"]
            else:
                row += [f"{x / width:.6f}", f"{y / height:.6f}", str(int(v))]
        lines.append(" ".join(row))
    return "\n".join(lines) + ("\n" if lines else "")


ROW_TOLERANCE = 1e-3
"""How far past [0, 1] a normalised value may lie (rounding of a box drawn to the edge)."""


def _row_problem(values: np.ndarray) -> str | None:
    """What is wrong with a row's 4 + 3K numbers (normalised box, then x y v per slot), if
    anything: the rows :func:`format_yolo_rows` writes have none of these."""
    if not np.isfinite(values).all():
        return "a value is not finite (nan or inf)"
    low, high = -ROW_TOLERANCE, 1 + ROW_TOLERANCE
    cx, cy, w, h = values[:4]
    if not (low <= cx <= high and low <= cy <= high):
        return f"box centre ({cx:g}, {cy:g}) is outside the image (normalised 0-1)"
    if not (0 < w <= high and 0 < h <= high):
        return f"box size {w:g} x {h:g} is not within (0, 1] of the image"
    kpts = values[4:].reshape(schema.NUM_KEYPOINTS, 3)
    for slot, (x, y, v) in zip(schema.KEYPOINT_NAMES, kpts):
        if v not in (0, 1, 2):
            return f"{slot} visibility {v:g} is not 0, 1 or 2"
        if v > 0 and not (low <= x <= high and low <= y <= high):
            return f"{slot} ({x:g}, {y:g}) is outside the image (normalised 0-1)"
    return None


def parse_yolo_rows(text: str, width: int, height: int, source: str = "<labels>") -> Shoots:
    """Inverse of :func:`format_yolo_rows`: rows -> :class:`Shoots` in pixels.

    Raises ``ValueError`` naming ``source`` and the line when a row is malformed.
    """
    expected = 5 + 3 * schema.NUM_KEYPOINTS
    classes, boxes, keypoints = [], [], []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != expected:
            raise ValueError(
                f"{source}:{number}: expected {expected} values (cls, box, 6 x (x y v)), "
                f"found {len(parts)}"
            )
        try:
            cls = int(parts[0])
            values = np.asarray([float(p) for p in parts[1:]], np.float64)
        except ValueError as error:
            raise ValueError(f"{source}:{number}: not a number ({error})") from None
        if not 0 <= cls < schema.NUM_CLASSES:
            raise ValueError(f"{source}:{number}: class id {cls} is not one of 0..1")
        problem = _row_problem(values)
        if problem:
            raise ValueError(f"{source}:{number}: {problem}")
        cx, cy, w, h = values[:4] * (width, height, width, height)
        boxes.append([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
        kpts = values[4:].reshape(schema.NUM_KEYPOINTS, 3).copy()
        kpts[:, 0] *= width
        kpts[:, 1] *= height
        kpts[kpts[:, 2] == schema.ABSENT] = 0.0
        classes.append(cls)
        keypoints.append(kpts)
    return Shoots.stack(classes, boxes, keypoints, [None] * len(classes))


def read_yolo_labels(path: Path, width: int, height: int) -> Shoots:
    """Read one label file; a missing file means an image without shoots."""
    path = Path(path)
    if not path.exists():
        return Shoots()
    return parse_yolo_rows(path.read_text(), width, height, source=str(path))


# --- COCO keypoints --------------------------------------------------------------


def coco_categories() -> list[dict[str, Any]]:
    """COCO ``categories``: one per class, all six keypoint slots named, pose lines as skeleton."""
    return [
        {
            "id": schema.coco_category_id(class_id),
            "name": name,
            "supercategory": "tea_shoot",
            "keypoints": list(schema.KEYPOINT_NAMES),
            "skeleton": schema.coco_skeleton(name),
            "class_keypoints": list(schema.CLASS_KEYPOINTS[name]),
        }
        for class_id, name in enumerate(schema.CLASS_NAMES)
    ]


def coco_image(
    image_id: int,
    file_name: str,
    width: int,
    height: int,
    mean_grey: float,
    **extra: Any,
) -> dict[str, Any]:
    """One COCO ``images`` entry with the lighting attributes (mean grey level and its bin)."""
    entry = {
        "id": image_id,
        "file_name": file_name,
        "width": int(width),
        "height": int(height),
        "mean_grey": round(float(mean_grey), 3),
        "lighting": schema.lighting_bin(mean_grey),
    }
    entry.update(extra)
    return entry


def coco_annotations(shoots: Shoots, image_id: int, first_id: int) -> list[dict[str, Any]]:
    """COCO keypoint annotations of one image, ``area = w * h``, ids from ``first_id``."""
    annotations = []
    for offset, (cls, box, kpts, occ) in enumerate(
        zip(shoots.classes, shoots.boxes, shoots.keypoints, shoots.occlusion)
    ):
        x1, y1, x2, y2 = (float(v) for v in box)
        w, h = x2 - x1, y2 - y1
        flat = []
        for x, y, v in kpts:
            flat += [0.0, 0.0, 0] if v == schema.ABSENT else [round(float(x), 3),
                                                               round(float(y), 3), int(v)]
        occlusion = None if math.isnan(occ) else round(float(occ), 4)
        annotations.append(
            {
                "id": first_id + offset,
                "image_id": image_id,
                "category_id": schema.coco_category_id(int(cls)),
                "bbox": [round(x1, 3), round(y1, 3), round(w, 3), round(h, 3)],
                "area": round(w * h, 3),
                "iscrowd": 0,
                "keypoints": flat,
                "num_keypoints": int(sum(1 for v in kpts[:, 2] if v > 0)),
                "occlusion": occlusion,
                "occlusion_level": schema.occlusion_level(occlusion),
            }
        )
    return annotations


def coco_document(
    images: list[dict[str, Any]], annotations: list[dict[str, Any]], description: str
) -> dict[str, Any]:
    """A complete COCO keypoints document."""
    return {
        "info": {"description": description, "version": "1.0"},
        "licenses": [],
        "categories": coco_categories(),
        "images": images,
        "annotations": annotations,
    }


def shoots_from_coco(annotations: list[dict[str, Any]]) -> Shoots:
    """COCO annotations of one image -> :class:`Shoots` (xywh -> xyxy)."""
    classes, boxes, keypoints, occlusion = [], [], [], []
    for ann in annotations:
        x, y, w, h = ann["bbox"]
        classes.append(schema.class_id_from_coco(ann["category_id"]))
        boxes.append([x, y, x + w, y + h])
        keypoints.append(np.asarray(ann["keypoints"], np.float64).reshape(-1, 3))
        occlusion.append(ann.get("occlusion"))
    return Shoots.stack(classes, boxes, keypoints, occlusion)


def write_json(path: Path, document: Any) -> None:
    """Write JSON deterministically (sorted keys are not used: order is meaningful)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=1, ensure_ascii=False) + "\n")
    tmp.replace(path)


# --- dataset.yaml ------------------------------------------------------------------


@dataclass
class DatasetInfo:
    """What ``dataset.yaml`` says about a converted dataset."""

    root: Path
    splits: dict[str, Path]
    names: tuple[str, ...]
    eval_oks_sigmas: tuple[float, ...]

    def image_dir(self, split: str) -> Path:
        if split not in self.splits:
            raise KeyError(f"{self.root / 'dataset.yaml'}: no split {split!r}")
        return self.splits[split]

    def label_dir(self, split: str) -> Path:
        return label_dir_for(self.image_dir(split))

    def coco_path(self, split: str) -> Path:
        return self.root / "annotations" / f"{split}.json"


def label_dir_for(image_dir: Path) -> Path:
    """YOLO convention: the label folder mirrors the image folder with ``images`` -> ``labels``."""
    parts = list(Path(image_dir).parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            return Path(*parts)
    raise ValueError(f"{image_dir}: image folder path has no 'images' component")


def dataset_yaml(
    root: Path, eval_oks_sigmas: tuple[float, ...] = schema.DEFAULT_EVAL_OKS_SIGMAS
) -> dict:
    """The content of ``dataset.yaml``: trains unchanged in Ultralytics, plus yolopc's keys.

    ``path`` is the absolute dataset root, since Ultralytics resolves a relative one against its
    own datasets folder; yolopc falls back to the YAML's folder when that path no longer exists
    (a moved dataset). It deliberately carries no ``kpt_oks_sigmas``: Ultralytics would use
    those in its training loss, where 0.05 stops keypoints from learning (docs/design.md section 4).
    """
    return {
        "path": str(Path(root).resolve()),
        "train": "images/train",
        "val": "images/val",
        "test": "images/test",
        "names": dict(enumerate(schema.CLASS_NAMES)),
        "kpt_shape": [schema.NUM_KEYPOINTS, 3],
        "flip_idx": list(schema.FLIP_IDX),
        "kpt_names": {i: list(schema.KEYPOINT_NAMES) for i in range(schema.NUM_CLASSES)},
        "class_keypoints": {name: list(kps) for name, kps in schema.CLASS_KEYPOINTS.items()},
        "eval_oks_sigmas": [float(s) for s in eval_oks_sigmas],
    }


def write_dataset_yaml(
    root: Path, eval_oks_sigmas: tuple[float, ...] = schema.DEFAULT_EVAL_OKS_SIGMAS
) -> Path:
    """Write ``ROOT/dataset.yaml`` (see :func:`dataset_yaml`)."""
    path = Path(root) / "dataset.yaml"
    header = (
        "# yolopc dataset: YOLO-pose labels (Ultralytics-compatible) + COCO keypoints in\n"
        "# annotations/. eval_oks_sigmas are the OKS sigmas used for judging, not for a loss.\n"
    )
    document = dataset_yaml(root, eval_oks_sigmas)
    path.write_text(header + yaml.safe_dump(document, sort_keys=False))
    return path


def load_dataset_yaml(path: Path) -> DatasetInfo:
    """Read ``dataset.yaml`` (or a folder holding one) and check the keys yolopc relies on."""
    path = Path(path)
    if path.is_dir():
        path = path / "dataset.yaml"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no dataset.yaml (run `yolopc convert` first)")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not valid YAML ({error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    kpt_shape = list(data.get("kpt_shape", []))
    if kpt_shape != [schema.NUM_KEYPOINTS, 3]:
        raise ValueError(f"{path}: kpt_shape must be [6, 3], found {data.get('kpt_shape')}")
    names = data.get("names")
    names = tuple(names[k] for k in sorted(names)) if isinstance(names, dict) else tuple(names)
    if names != schema.CLASS_NAMES:
        raise ValueError(f"{path}: names must be {list(schema.CLASS_NAMES)}, found {list(names)}")
    # A converted dataset's YAML sits in its root: that folder wins, so a copied or moved
    # dataset reads its own files. A YAML kept elsewhere points at its data with ``path``.
    base = Path(data.get("path") or ".")
    root = base if base.is_absolute() else (path.parent / base).resolve()
    if (path.parent / "images").is_dir():
        root = path.parent.resolve()
    elif not root.is_dir():
        if data.get("path"):
            raise FileNotFoundError(f"{path}: its path {data['path']!r} is no folder ({root})")
        root = path.parent.resolve()
    splits = {s: root / data[s] for s in SPLITS if data.get(s)}
    sigmas = tuple(float(s) for s in data.get("eval_oks_sigmas", schema.DEFAULT_EVAL_OKS_SIGMAS))
    if len(sigmas) != schema.NUM_KEYPOINTS or any(s <= 0 for s in sigmas):
        raise ValueError(f"{path}: eval_oks_sigmas must be 6 positive numbers, found {sigmas}")
    return DatasetInfo(root=root, splits=splits, names=names, eval_oks_sigmas=sigmas)


def image_files(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
