"""COCO files in and out of the evaluator.

- Ground truth: ``annotations/{split}.json`` as a converted dataset holds it (docs/design.md
  section 6): categories as ``formats.coco_categories`` (ids 1 and 2, six keypoint slots each),
  images with a ``lighting`` bin, annotations with ``occlusion`` (a fraction, or null).
- Depth (optional): a folder of the images' depth maps and the camera
  (:class:`~yolopc.data.depth_maps.DepthMaps`), found by each image's ``file_name`` and read at
  its ``width`` x ``height``, for the picking point's error in millimetres.
- Results: the standard COCO results format, a JSON list of
  ``{"image_id", "category_id", "bbox": [x, y, w, h], "score", "keypoints": [x, y, v] * 6}``
  in pixels (``v`` is the keypoint confidence; no metric reads it).

Every error names the file and the entry at fault.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.data.depth_maps import DepthMaps
from yolopc.data.formats import Shoots, shoots_from_coco
from yolopc.detections import Detections
from yolopc.metrics.breakdown import LIGHTING_ORDER, Evaluator
from yolopc.metrics.detection import MAX_DETECTIONS, OWNED

KEYPOINT_VALUES = 3 * schema.NUM_KEYPOINTS
CATEGORY_IDS = tuple(schema.coco_category_id(k) for k in range(schema.NUM_CLASSES))


@dataclass
class CocoImage:
    """One image of a COCO ground-truth file: its id, file name, shoots, lighting bin and
    size in pixels (None where the file does not give it)."""

    image_id: int
    file_name: str
    shoots: Shoots
    lighting: str | None
    width: int | None = None
    height: int | None = None


def load_coco_ground_truth(path: str | Path) -> dict[int, CocoImage]:
    """Read a COCO keypoints ground-truth file: image id -> :class:`CocoImage`, in file order."""
    path = Path(path)
    document = _read_json(path)
    if not isinstance(document, dict) or not all(
        isinstance(document.get(key), list) for key in ("images", "annotations", "categories")
    ):
        raise ValueError(f"{path}: expected a COCO document with images, annotations and "
                         f"categories lists")
    _check_categories(path, document["categories"])
    images: dict[int, dict[str, Any]] = {}
    for image in document["images"]:
        if not isinstance(image, dict) or "id" not in image:
            raise ValueError(f"{path}: every image needs an id, found {image!r}")
        lighting = image.get("lighting")
        if lighting is not None and lighting not in LIGHTING_ORDER:
            raise ValueError(f"{path}: image {image.get('id')}: lighting {lighting!r} is not one "
                             f"of {LIGHTING_ORDER}")
        images[image["id"]] = image
    annotations: dict[int, list[dict[str, Any]]] = {image_id: [] for image_id in images}
    for ann in document["annotations"]:
        where = f"{path}: annotation {ann.get('id')}"
        if ann.get("image_id") not in images:
            raise ValueError(f"{where}: image_id {ann.get('image_id')!r} is not in images")
        if ann.get("category_id") not in CATEGORY_IDS:
            raise ValueError(f"{where}: category_id {ann.get('category_id')!r} is not one of "
                             f"{list(CATEGORY_IDS)}")
        if ann.get("iscrowd"):
            raise ValueError(f"{where}: crowd annotations are not supported")
        _check_length(where, "bbox", ann.get("bbox"), 4)
        _check_length(where, "keypoints", ann.get("keypoints"), KEYPOINT_VALUES)
        annotations[ann["image_id"]].append(ann)
    return {
        image_id: CocoImage(image_id, str(image.get("file_name", "")),
                            shoots_from_coco(annotations[image_id]), image.get("lighting"),
                            image.get("width"), image.get("height"))
        for image_id, image in images.items()
    }


def load_coco_results(
    path: str | Path, ground_truth: Mapping[int, CocoImage]
) -> dict[int, Detections]:
    """Read a COCO results file: image id -> :class:`Detections`, for every ground-truth image.

    Images without results get empty predictions. ``bbox`` is required (box metrics need it).
    """
    path = Path(path)
    results = _read_json(path)
    if not isinstance(results, list):
        raise ValueError(f"{path}: expected a JSON list of COCO results")
    rows: dict[int, list[dict[str, Any]]] = {image_id: [] for image_id in ground_truth}
    for index, result in enumerate(results):
        where = f"{path}: result {index}"
        if not isinstance(result, dict):
            raise ValueError(f"{where}: expected an object, found {type(result).__name__}")
        missing = [k for k in ("image_id", "category_id", "bbox", "score", "keypoints")
                   if k not in result]
        if missing:
            raise ValueError(f"{where}: missing {', '.join(missing)}")
        if result["image_id"] not in rows:
            raise ValueError(f"{where}: image_id {result['image_id']!r} is not an image of the "
                             f"ground truth")
        if result["category_id"] not in CATEGORY_IDS:
            raise ValueError(f"{where}: category_id {result['category_id']!r} is not one of "
                             f"{list(CATEGORY_IDS)}")
        if not isinstance(result["score"], (int, float)):
            raise ValueError(f"{where}: score must be a number, found {result['score']!r}")
        _check_length(where, "bbox", result["bbox"], 4)
        _check_length(where, "keypoints", result["keypoints"], KEYPOINT_VALUES)
        rows[result["image_id"]].append(result)
    return {image_id: _predictions(found) for image_id, found in rows.items()}


def coco_results(predictions: Mapping[int, Detections]) -> list[dict[str, Any]]:
    """Detections (image id -> :class:`Detections`) as COCO results, boxes as xywh.

    The slots a detection's class does not own are written as ``0, 0, 0``.
    """
    results = []
    for image_id, pred in predictions.items():
        for cls, score, box, kpts in zip(pred.classes, pred.scores, pred.boxes, pred.keypoints):
            x1, y1, x2, y2 = (float(v) for v in box)
            owned_kpts = np.where(OWNED[int(cls)][:, None], kpts, 0.0)
            results.append({
                "image_id": image_id,
                "category_id": schema.coco_category_id(int(cls)),
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "score": float(score),
                "keypoints": [float(v) for v in owned_kpts.reshape(-1)],
            })
    return results


def evaluate_coco_files(
    gt_path: str | Path,
    results_path: str | Path,
    sigmas: Sequence[float] | None = None,
    max_detections: int = MAX_DETECTIONS,
    breakdowns: bool = True,
    depth: DepthMaps | None = None,
) -> dict:
    """Every metric of a COCO results file against a COCO ground-truth file.

    ``sigmas``: the dataset's ``eval_oks_sigmas`` (``formats.load_dataset_yaml``); None means
    ``schema.DEFAULT_EVAL_OKS_SIGMAS``. ``depth``: the images' depth maps and camera, for the
    picking point's error in mm (an image without a map counts as ``no_depth``); the ground
    truth must then give each image's ``file_name``, ``width`` and ``height``.
    """
    ground_truth = load_coco_ground_truth(gt_path)
    predictions = load_coco_results(results_path, ground_truth)
    evaluator = Evaluator(schema.DEFAULT_EVAL_OKS_SIGMAS if sigmas is None else sigmas,
                          max_detections, breakdowns)
    for image_id, image in ground_truth.items():
        depth_mm = _depth_of(gt_path, image, depth) if depth is not None else None
        evaluator.update(image.shoots, predictions[image_id], image_id, image.lighting,
                         depth_mm=depth_mm, camera=None if depth_mm is None else depth.camera)
    return evaluator.compute()


def _depth_of(gt_path: str | Path, image: CocoImage, depth: DepthMaps) -> np.ndarray | None:
    size = (image.width, image.height)
    if not image.file_name or not all(isinstance(v, int) and v > 0 for v in size):
        raise ValueError(f"{gt_path}: image {image.image_id} needs a file_name, width and "
                         f"height to find and check its depth map")
    return depth.read(image.file_name, size)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from None


def _check_categories(path: Path, categories: list[dict[str, Any]]) -> None:
    for category in categories:
        category_id = category.get("id")
        if category_id not in CATEGORY_IDS:
            raise ValueError(f"{path}: category id {category_id!r} is not one of "
                             f"{list(CATEGORY_IDS)} ({', '.join(schema.CLASS_NAMES)})")
        expected = schema.CLASS_NAMES[schema.class_id_from_coco(category_id)]
        if category.get("name") != expected:
            raise ValueError(f"{path}: category {category_id} is {category.get('name')!r}, "
                             f"expected {expected!r}")
        if len(category.get("keypoints", [])) != schema.NUM_KEYPOINTS:
            raise ValueError(f"{path}: category {expected} has "
                             f"{len(category.get('keypoints', []))} keypoints, expected "
                             f"{schema.NUM_KEYPOINTS} slots")


def _check_length(where: str, key: str, values: Any, expected: int) -> None:
    layout = "6 x [x, y, v]" if key == "keypoints" else "[x, y, w, h]"
    if not isinstance(values, list) or len(values) != expected:
        found = len(values) if isinstance(values, list) else type(values).__name__
        raise ValueError(f"{where}: {key} must hold {expected} numbers ({layout}), found {found}")
    if not all(isinstance(v, (int, float)) for v in values):
        raise ValueError(f"{where}: {key} must hold {expected} numbers ({layout}), found "
                         f"{values!r}")


def _predictions(results: list[dict[str, Any]]) -> Detections:
    if not results:
        return Detections()
    boxes = np.asarray([r["bbox"] for r in results], np.float64)
    boxes[:, 2:] += boxes[:, :2]
    return Detections(
        classes=np.asarray([schema.class_id_from_coco(r["category_id"]) for r in results]),
        scores=np.asarray([r["score"] for r in results], np.float64),
        boxes=boxes,
        keypoints=np.asarray([r["keypoints"] for r in results], np.float64).reshape(
            -1, schema.NUM_KEYPOINTS, 3
        ),
    )
