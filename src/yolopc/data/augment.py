"""Offline augmentation of a converted dataset's train split (the paper grows 630 images to 1600).

Six methods in equal shares: ``gaussian_blur``, ``salt_pepper``, ``brightness_up``,
``brightness_down``, ``rotation`` and ``horizontal_flip``. Each augmented image is written next to
the originals as ``images/train/{stem}__{method}_{k:03d}.jpg`` with its YOLO label, its COCO entry
in ``annotations/train.json`` and its manifest entry, both recording the source and the method's
parameters. Val and test are never touched.

Coordinates are continuous pixels (pixel centres at +0.5, as Labelme and COCO use them): a
horizontal flip maps ``x -> W - x`` and a rotation turns about the image centre ``(W/2, H/2)``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import albumentations as A
import cv2
import numpy as np

from yolopc import schema
from yolopc.data.formats import (
    Shoots,
    coco_annotations,
    coco_image,
    format_yolo_rows,
    load_dataset_yaml,
    shoots_from_coco,
    write_json,
)
from yolopc.data.imageio import decode_image, mean_grey, read_image, write_image
from yolopc.data.transforms import horizontal_flip, warp_image
from yolopc.progress import progress_bar

METHODS: tuple[str, ...] = (
    "gaussian_blur",
    "salt_pepper",
    "brightness_up",
    "brightness_down",
    "rotation",
    "horizontal_flip",
)
"""The paper's six augmentation methods, in the order that gets the remainder of a split."""

MIN_ROTATION_DEG = 5.0
"""Smallest rotation magnitude: a rotation below it would be a near copy of its source."""


@dataclass
class Augmentation:
    """One augmented image: (H, W, 3) uint8 BGR pixels, its shoots and what was done.

    ``kept`` holds, for each shoot of ``shoots``, its index among the source's shoots;
    ``problems`` are ``{"shoot", "keypoint", "problem"}`` records (no file yet).
    """

    image: np.ndarray
    shoots: Shoots
    kept: list[int]
    params: dict[str, Any]
    problems: list[dict[str, Any]] = field(default_factory=list)


# --- one image -------------------------------------------------------------------------------


def sample_params(method: str, rng: np.random.Generator, rotate_limit: float) -> dict[str, Any]:
    """The method's random parameters, drawn once so that they can be recorded and replayed."""
    if method == "gaussian_blur":
        return {"kernel": int(rng.choice((3, 5, 7))), "sigma": round(rng.uniform(0.8, 2.0), 3)}
    if method == "salt_pepper":
        return {
            "amount": round(rng.uniform(0.01, 0.04), 4),
            "salt_vs_pepper": 0.5,
            "seed": int(rng.integers(2**31)),
        }
    if method in ("brightness_up", "brightness_down"):
        shift = round(rng.uniform(0.15, 0.3), 3)
        return {"brightness": shift if method == "brightness_up" else -shift}
    if method == "rotation":
        magnitude = rng.uniform(MIN_ROTATION_DEG, rotate_limit)
        return {"angle_deg": round(float(magnitude * rng.choice((-1.0, 1.0))), 3)}
    return {}


def _pixel_transform(method: str, params: dict[str, Any]) -> A.BasicTransform:
    """The albumentations transform that applies ``params`` exactly (no further randomness)."""
    if method == "gaussian_blur":
        kernel, sigma = params["kernel"], params["sigma"]
        return A.GaussianBlur(blur_limit=(kernel, kernel), sigma_limit=(sigma, sigma), p=1.0)
    if method == "salt_pepper":
        amount, salt = params["amount"], params["salt_vs_pepper"]
        return A.SaltAndPepper(amount=(amount, amount), salt_vs_pepper=(salt, salt), p=1.0)
    if method in ("brightness_up", "brightness_down"):
        shift = params["brightness"]
        return A.RandomBrightnessContrast(
            brightness_limit=(shift, shift), contrast_limit=(0.0, 0.0), p=1.0
        )
    raise ValueError(f"{method} is not a pixel-only method")


def rotation_matrix(angle_deg: float, width: int, height: int) -> np.ndarray:
    """(2, 3) affine matrix of a rotation about the image centre, in continuous pixel coordinates.

    Positive angles turn counter-clockwise on screen (OpenCV's convention); ``p' = M @ (x, y, 1)``.
    """
    return cv2.getRotationMatrix2D((width / 2, height / 2), angle_deg, 1.0)


def rotate_image(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Warp (H, W, 3) pixels with a (2, 3) continuous-coordinate ``matrix``; uncovered pixels are
    black."""
    height, width = image.shape[:2]
    return warp_image(image, np.vstack([matrix, (0.0, 0.0, 1.0)]), (width, height), border=0)


def _rotated_box(
    box: np.ndarray, matrix: np.ndarray, points: np.ndarray, width: int, height: int
) -> np.ndarray | None:
    """Box of the rotated inscribed ellipse of ``box`` (xyxy px), grown to hold ``points``
    ((K, 2) px, the shoot's keypoints that stay in the frame), clipped; None when nothing is left.
    """
    x1, y1, x2, y2 = box
    centre = matrix @ ((x1 + x2) / 2, (y1 + y2) / 2, 1.0)
    cos, sin = abs(matrix[0, 0]), abs(matrix[0, 1])
    half_w, half_h = (x2 - x1) / 2, (y2 - y1) / 2
    extent = np.hypot((half_w * cos, half_w * sin), (half_h * sin, half_h * cos))
    corners = np.vstack([centre - extent, centre + extent, points])
    low = np.clip(corners.min(axis=0), 0, (width, height))
    high = np.clip(corners.max(axis=0), 0, (width, height))
    if np.any(high <= low):
        return None
    return np.concatenate([low, high])


def rotate_shoots(
    shoots: Shoots, matrix: np.ndarray, width: int, height: int
) -> tuple[Shoots, list[int], list[dict[str, Any]]]:
    """Rotate shoots with ``matrix`` (:func:`rotation_matrix`) in a ``width`` x ``height`` frame.

    A labelled keypoint that leaves the frame becomes absent; a shoot whose box leaves the frame
    is dropped. Returns the shoots, the source index of each kept shoot, and the problems.
    """
    kept, problems, boxes, keypoints = [], [], [], []
    for i, (box, kpts) in enumerate(zip(shoots.boxes, shoots.keypoints)):
        kpts = kpts.copy()
        labelled = kpts[:, 2] != schema.ABSENT
        kpts[labelled, :2] = kpts[labelled, :2] @ matrix[:, :2].T + matrix[:, 2]
        x, y = kpts[:, 0], kpts[:, 1]
        inside = labelled & (x >= 0) & (x <= width) & (y >= 0) & (y <= height)
        new_box = _rotated_box(box, matrix, kpts[inside, :2], width, height)
        if new_box is None:
            problems.append(
                {"shoot": i, "keypoint": None, "problem": "box rotated out of the frame; dropped"}
            )
            continue
        for slot in np.flatnonzero(labelled & ~inside):
            problems.append(
                {
                    "shoot": i,
                    "keypoint": schema.KEYPOINT_NAMES[slot],
                    "problem": "keypoint rotated out of the frame; now absent",
                }
            )
        kpts[~inside] = 0.0
        kept.append(i)
        boxes.append(new_box)
        keypoints.append(kpts)
    rotated = Shoots(
        shoots.classes[kept],
        np.asarray(boxes, np.float64).reshape(-1, 4),
        np.asarray(keypoints, np.float64).reshape(-1, schema.NUM_KEYPOINTS, 3),
        shoots.occlusion[kept],
    )
    return rotated, kept, problems


def augment_image(
    image: np.ndarray, shoots: Shoots, method: str, rng: np.random.Generator,
    rotate_limit: float = 30.0,
) -> Augmentation:
    """Apply one method to (H, W, 3) uint8 BGR pixels and their shoots (pixels, see formats)."""
    params = sample_params(method, rng, rotate_limit)
    height, width = image.shape[:2]
    everything = list(range(len(shoots)))
    if method == "rotation":
        matrix = rotation_matrix(params["angle_deg"], width, height)
        params.update(centre=[width / 2, height / 2], matrix=matrix.tolist())
        rotated, kept, problems = rotate_shoots(shoots, matrix, width, height)
        params["kept_shoots"] = kept
        return Augmentation(rotate_image(image, matrix), rotated, kept, params, problems)
    if method == "horizontal_flip":
        flipped_image, flipped = horizontal_flip(image, shoots)
        return Augmentation(flipped_image, flipped, everything, params)
    pixels = A.Compose([_pixel_transform(method, params)], seed=params.get("seed"))(image=image)
    return Augmentation(pixels["image"], shoots, everything, params)


# --- the dataset ------------------------------------------------------------------------------


@dataclass
class _Original:
    """An original train image: its manifest entry, COCO entry and COCO annotations."""

    file: str
    manifest_entry: dict[str, Any]
    coco_entry: dict[str, Any]
    annotations: list[dict[str, Any]]


def _check_methods(methods: Sequence[str] | None) -> list[str]:
    chosen = list(METHODS if methods is None else methods)
    unknown = [m for m in chosen if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown augmentation method(s) {unknown}; valid: {list(METHODS)}")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"augmentation methods repeat: {chosen}")
    if not chosen:
        raise ValueError(f"no augmentation method chosen; valid: {list(METHODS)}")
    return chosen


def split_counts(n_augmented: int, methods: Sequence[str]) -> dict[str, int]:
    """Equal shares of ``n_augmented`` images; the remainder goes to the first methods."""
    share, remainder = divmod(n_augmented, len(methods))
    return {m: share + (i < remainder) for i, m in enumerate(methods)}


def _forget_augmented(manifest: dict, coco: dict, image_dir: str) -> list[str]:
    """Drop earlier augmented images from the manifest and COCO; returns their files."""
    earlier = {e["file"] for e in manifest["images"] if e.get("augmentation")}
    manifest["images"] = [e for e in manifest["images"] if e["file"] not in earlier]
    dropped = {
        image["id"] for image in coco["images"]
        if image.get("augmentation") or f"{image_dir}/{image['file_name']}" in earlier
    }
    coco["images"] = [image for image in coco["images"] if image["id"] not in dropped]
    coco["annotations"] = [a for a in coco["annotations"] if a["image_id"] not in dropped]
    return sorted(earlier)


def _originals(manifest: dict, coco: dict, image_dir: str, manifest_path: Path) -> list[_Original]:
    """The original train images, sorted by file name, each matched to its manifest entry."""
    entries = {e["file"]: e for e in manifest["images"] if e.get("split") == "train"}
    by_image: dict[int, list[dict[str, Any]]] = {image["id"]: [] for image in coco["images"]}
    for ann in coco["annotations"]:
        by_image[ann["image_id"]].append(ann)
    originals = []
    for image in sorted(coco["images"], key=lambda image: image["file_name"]):
        file = f"{image_dir}/{image['file_name']}"
        if file not in entries:
            raise ValueError(f"{manifest_path}: no train entry for {file} (annotations/train.json)")
        originals.append(_Original(file, entries[file], image, by_image[image["id"]]))
    return originals


def _read_json(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing (run `yolopc convert` first)")
    return json.loads(path.read_text())


def _augmented_copy(root: Path, image_dir_name: str, label_dir: Path, original: Any,
                    method: str, k: int, seed: int, rotate_limit: float, image_id: int,
                    first_ann_id: int) -> tuple[dict, list[dict], dict, list[dict]]:
    """The ``k``-th image that ``method`` makes from ``original``, written with its label
    file; returns its COCO image entry, COCO annotations, manifest entry and problems."""
    rng = np.random.default_rng((seed, METHODS.index(method), k))
    result = augment_image(
        read_image(root / original.file), shoots_from_coco(original.annotations), method, rng,
        rotate_limit,
    )
    name = f"{Path(original.file).stem}__{method}_{k:03d}.jpg"
    path = root / image_dir_name / name
    write_image(path, result.image)
    data = path.read_bytes()
    height, width = result.image.shape[:2]
    (label_dir / f"{path.stem}.txt").write_text(format_yolo_rows(result.shoots, width, height))
    augmentation = {"method": method, "params": result.params, "source_image": original.file}
    image = coco_image(image_id, name, width, height, mean_grey(decode_image(data, str(path))),
                       source=original.coco_entry.get("source"), augmentation=augmentation)
    annotations = coco_annotations(result.shoots, image_id, first_ann_id)
    for ann, i in zip(annotations, result.kept):
        source_ann = original.annotations[i]
        ann.update({key: source_ann[key] for key in ("occlusion", "occlusion_level")
                    if key in source_ann})
    file = f"{image_dir_name}/{name}"
    entry = {"file": file, "split": "train", "sha256": hashlib.sha256(data).hexdigest(),
             "source": original.manifest_entry.get("source"), "augmentation": augmentation}
    return image, annotations, entry, [{"file": file, **problem} for problem in result.problems]


def augment_dataset(
    root: Path,
    target: int,
    methods: Sequence[str] | None = None,
    seed: int = 0,
    rotate_limit: float = 30.0,
    progress: bool = False,
) -> dict[str, Any]:
    """Grow the train split of the converted dataset at ``root`` to exactly ``target`` images.

    ``target - n_original`` augmented images are split equally over ``methods`` (all six by
    default). Sources cycle through the originals shuffled by ``seed``, method after method, so
    every original serves about equally often overall and within each method. Rotations
    are uniform in ``[-rotate_limit, rotate_limit]`` degrees with a magnitude of at least 5.
    Earlier augmented images are replaced, so a re-run with the same arguments gives the same files.
    Returns the ``augmentation`` section written to ``manifest.json``.
    """
    chosen = _check_methods(methods)
    if "rotation" in chosen and rotate_limit < MIN_ROTATION_DEG:
        raise ValueError(f"rotate_limit must be >= {MIN_ROTATION_DEG} deg, got {rotate_limit}")
    root = Path(root).resolve()
    info = load_dataset_yaml(root)
    if info.root != root:
        raise ValueError(
            f"{root / 'dataset.yaml'}: its path points to {info.root}, not to this folder "
            f"(a copied dataset?); fix `path` so that augmentation writes where it is asked to"
        )
    image_dir, label_dir = info.image_dir("train"), info.label_dir("train")
    image_dir_name = image_dir.relative_to(root).as_posix()
    manifest_path, coco_path = root / "manifest.json", info.coco_path("train")
    manifest, coco = _read_json(manifest_path), _read_json(coco_path)

    earlier = _forget_augmented(manifest, coco, image_dir_name)
    originals = _originals(manifest, coco, image_dir_name, manifest_path)
    if target < len(originals):
        raise ValueError(
            f"target {target} is below the {len(originals)} original train images; "
            f"augmentation only adds images"
        )
    if target > len(originals) and not originals:
        raise ValueError(f"{coco_path}: no original train images to augment")
    counts = split_counts(target - len(originals), chosen)
    for file in earlier:
        (root / file).unlink(missing_ok=True)
        (label_dir / f"{Path(file).stem}.txt").unlink(missing_ok=True)

    order = np.random.default_rng(seed).permutation(len(originals))
    jobs = [(m, k) for m in chosen for k in range(counts[m])]
    next_image_id = max((image["id"] for image in coco["images"]), default=0) + 1
    next_ann_id = max((ann["id"] for ann in coco["annotations"]), default=0) + 1
    problems: list[dict[str, Any]] = []
    bar = progress_bar(jobs, enabled=progress, desc="augment", unit="image")
    for j, (method, k) in enumerate(bar):
        original = originals[order[j % len(originals)]]
        image, annotations, entry, found = _augmented_copy(
            root, image_dir_name, label_dir, original, method, k, seed, rotate_limit,
            next_image_id, next_ann_id)
        coco["images"].append(image)
        coco["annotations"] += annotations
        manifest["images"].append(entry)
        problems += found
        next_image_id += 1
        next_ann_id += len(annotations)

    report = {
        "target": target,
        "seed": seed,
        "methods": chosen,
        "rotate_limit": rotate_limit,
        "counts": counts,
        "original_train_images": len(originals),
        "problems": problems,
    }
    manifest["augmentation"] = report
    write_json(coco_path, coco)
    write_json(manifest_path, manifest)
    return report


def format_augment_report(report: dict[str, Any], max_problems: int = 10) -> str:
    """A terminal summary of :func:`augment_dataset`'s report: counts, then the first problems."""
    counts = report["counts"]
    lines = [
        f"train split: {report['target']} images = {report['original_train_images']} original"
        f" + {sum(counts.values())} augmented (seed {report['seed']})"
    ]
    width = max((len(method) for method in counts), default=0)
    lines += [f"  {method:<{width}}  {n}" for method, n in counts.items()]
    problems = report["problems"]
    lines.append(f"problems: {len(problems)}")
    for problem in problems[:max_problems]:
        where = f"shoot {problem['shoot']}" + (
            f" {problem['keypoint']}" if problem["keypoint"] else "")
        lines.append(f"  {problem['file']}: {where}: {problem['problem']}")
    if len(problems) > max_problems:
        lines.append(f"  ... and {len(problems) - max_problems} more (see manifest.json)")
    return "\n".join(lines)
