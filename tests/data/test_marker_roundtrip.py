"""Keypoints stay on the image content they label through every geometric step.

Every keypoint gets a marker: a Gaussian blob of green centred on it, drawn with pixel (i, j)
centred at (i + 0.5, j + 0.5). A transform moves image and labels together; the blob's
centroid in the output must sit on the moved label. The centroid finds a blob's centre to
about 0.03 px; a half-pixel slip anywhere (a flip to ``W - 1 - x``, a warp without the
half-pixel shifts, labels scaled by the aimed ratio instead of the rounded size) moves markers
by 0.2 px or more.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from yolopc import schema
from yolopc.data.augment import METHODS, augment_image
from yolopc.data.dataset import TeaShootDataset, unpack_sample
from yolopc.data.formats import Shoots, format_yolo_rows, write_dataset_yaml
from yolopc.data.imageio import write_image
from yolopc.data.transforms import (
    AugmentConfig,
    horizontal_flip,
    letterbox,
    letterbox_to_original,
    mosaic,
    random_affine,
    resize_long_side,
    vertical_flip,
)

SIGMA = 2.5
"""Marker blob sigma in the source image, pixels."""
SPACING = 20
"""Distance between neighbouring markers in the source image, pixels."""
TOLERANCE = 0.15
"""Largest distance (output pixels) between a moved label and its marker's centroid."""
_FLOOR = 120
"""Green levels at or below this are left out of a centroid (background and blob tails)."""
_CONTENT = 150
"""Red is 255 on the source image; below this a pixel is padding or a border fill."""


def marker_scene(width: int, height: int, seed: int) -> tuple[np.ndarray, Shoots]:
    """(H, W, 3) uint8 BGR image with a marker on every keypoint of its Bud2 shoots.

    Keypoints sit on a grid of ``SPACING`` px at random sub-pixel offsets; each block of 2 x 3
    grid points makes one shoot, boxed tightly. Red marks the image's own pixels.
    """
    rng = np.random.default_rng(seed)
    columns = np.arange(SPACING // 2, width - SPACING // 2 + 1, SPACING)
    rows = np.arange(SPACING // 2, height - SPACING // 2 + 1, SPACING)
    blocks = [np.stack(np.meshgrid(columns[c : c + 3], rows[r : r + 2]), -1).reshape(-1, 2)
              for r in range(0, len(rows) - 1, 2) for c in range(0, len(columns) - 2, 3)]
    xy = np.asarray(blocks, np.float64) + rng.uniform(0.0, 1.0, (len(blocks), 6, 2))
    keypoints = np.concatenate([xy, np.full((*xy.shape[:2], 1), schema.VISIBLE)], axis=2)
    boxes = np.concatenate([xy.min(axis=1) - 1, xy.max(axis=1) + 1], axis=1)
    shoots = Shoots(np.full(len(xy), schema.CLASS_IDS["Bud2"]), boxes, keypoints,
                    np.full(len(xy), np.nan))
    points = xy.reshape(-1, 2)
    return _marker_image(width, height, points), shoots


def _marker_image(width: int, height: int, points: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: green Gaussian blobs centred on ``points`` ((M, 2) px), red 255."""
    xs, ys = np.arange(width) + 0.5, np.arange(height) + 0.5
    green = np.zeros((height, width))
    for x, y in points:
        green += 255 * np.exp(-((xs[None] - x) ** 2 + (ys[:, None] - y) ** 2) / (2 * SIGMA**2))
    image = np.zeros((height, width, 3), np.uint8)
    image[..., 1] = np.round(green.clip(0, 255))
    image[..., 2] = 255
    return image


def marker_centre(image: np.ndarray, point: np.ndarray, radius: float) -> np.ndarray | None:
    """(2,) xy centroid of the blob within ``radius`` px of ``point``; None where that window
    leaves the frame or holds padding, so that the blob may be cut."""
    height, width = image.shape[:2]
    x0, y0 = np.floor(point - radius).astype(int)
    x1, y1 = np.ceil(point + radius).astype(int)
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        return None
    window = image[y0:y1, x0:x1]
    if window[..., 2].min() < _CONTENT:
        return None
    weight = np.clip(window[..., 1].astype(np.float64) - _FLOOR, 0, None)
    if not weight.any():
        return None
    rows, cols = np.mgrid[y0:y1, x0:x1] + 0.5
    return np.array([(weight * cols).sum(), (weight * rows).sum()]) / weight.sum()


def window_radius(gain: float = 1.0) -> float:
    """Half side (output px) of the window a marker is measured in: it holds the blob above
    ``_FLOOR`` (1.23 sigma) with a margin; ``gain``: largest output px per source px."""
    return 2 * SIGMA * gain + 1


def marker_errors(image: np.ndarray, shoots: Shoots, gain: float = 1.0) -> np.ndarray:
    """(M,) distances (px) from each labelled keypoint to its marker's centroid, for markers
    that can be measured; ``gain``: largest output px per source px."""
    radius = window_radius(gain)
    labelled = shoots.keypoints[shoots.keypoints[..., 2] != schema.ABSENT][:, :2]
    errors = []
    for point in labelled:
        if np.sum(np.hypot(*(labelled - point).T) < radius + 1.5 * SIGMA * gain) > 1:
            continue  # a neighbour's blob would reach into the window
        centre = marker_centre(image, point, radius)
        if centre is not None:
            errors.append(np.hypot(*(centre - point)))
    return np.asarray(errors)


def test_markers_are_centred_on_their_keypoints() -> None:
    image, shoots = marker_scene(120, 100, seed=0)
    errors = marker_errors(image, shoots)
    assert len(errors) == shoots.keypoints.shape[0] * schema.NUM_KEYPOINTS == 24
    assert errors.max() < 0.05


@pytest.mark.parametrize("size, imgsz", [((120, 90), 96), ((97, 61), 128), ((90, 121), 64),
                                         ((131, 77), 100)])
def test_letterbox_keeps_keypoints_on_their_markers(size, imgsz) -> None:
    image, shoots = marker_scene(*size, seed=1)
    boxed, moved, ratio_pad = letterbox(image, shoots, imgsz)
    errors = marker_errors(boxed, moved, max(ratio_pad.ratio))
    assert len(errors) >= 6
    assert errors.max() < TOLERANCE


@pytest.mark.parametrize("size, imgsz", [((120, 90), 96), ((97, 61), 128), ((131, 77), 100)])
def test_letterbox_to_original_maps_each_marker_back_onto_its_label(size, imgsz) -> None:
    image, shoots = marker_scene(*size, seed=2)
    boxed, _, ratio_pad = letterbox(image, shoots, imgsz)
    radius = window_radius(max(ratio_pad.ratio))
    labels = shoots.keypoints[..., :2].reshape(-1, 2)
    for label in labels:
        centre = marker_centre(boxed, label * ratio_pad.ratio + ratio_pad.pad, radius)
        assert np.hypot(*(letterbox_to_original(centre, ratio_pad) - label)) < TOLERANCE


@pytest.mark.parametrize("seed", range(4))
def test_random_affine_keeps_keypoints_on_their_markers(seed) -> None:
    image, shoots = marker_scene(131, 97, seed=seed)
    rng = np.random.default_rng(seed)
    warped, moved, matrix = random_affine(image, shoots, rng, degrees=40, translate=0.1,
                                          scale=0.3, shear=5, out_size=112)
    gain = float(np.abs(np.linalg.eigvals(matrix[:2, :2])).max())
    errors = marker_errors(warped, moved, max(gain, 1.0))
    assert len(errors) >= 4
    assert errors.max() < TOLERANCE


def test_mosaic_keeps_keypoints_on_their_markers() -> None:
    errors = []
    for seed in range(3):
        tiles = [resize_long_side(*marker_scene(120, 100, seed=4 * seed + k), 96)[:2]
                 for k in range(4)]
        image, shoots = mosaic(tiles, 96, np.random.default_rng(seed), degrees=10,
                               translate=0.1, scale=0.2)
        errors.append(marker_errors(image, shoots, 1.2 * 96 / 120))
    errors = np.concatenate(errors)
    assert len(errors) >= 10
    assert errors.max() < TOLERANCE


@pytest.mark.parametrize("flip", [horizontal_flip, vertical_flip])
def test_flips_keep_keypoints_on_their_markers(flip) -> None:
    image, shoots = marker_scene(121, 83, seed=5)
    errors = marker_errors(*flip(image, shoots))
    assert len(errors) == shoots.keypoints.shape[0] * schema.NUM_KEYPOINTS == 24
    assert errors.max() < TOLERANCE


@pytest.fixture(scope="module")
def marker_dataset(tmp_path_factory) -> Path:
    """A train split of marker images (PNG) with their YOLO label files."""
    root = tmp_path_factory.mktemp("markers")
    for index, size in enumerate([(120, 100), (100, 130), (133, 71)]):
        image, shoots = marker_scene(*size, seed=10 + index)
        write_image(root / "images" / "train" / f"m{index}.png", image)
        label = root / "labels" / "train" / f"m{index}.txt"
        label.parent.mkdir(parents=True, exist_ok=True)
        label.write_text(format_yolo_rows(shoots, *size))
    write_dataset_yaml(root)
    return root


def test_loader_validation_samples_keep_keypoints_on_their_markers(marker_dataset) -> None:
    dataset = TeaShootDataset(marker_dataset, "train", imgsz=96)
    for index in range(len(dataset)):
        sample = dataset[index]
        image, shoots = unpack_sample(sample)
        ratio_pad = sample["ratio_pad"]
        errors = marker_errors(image, shoots, max(ratio_pad.ratio))
        assert len(errors) >= 3
        assert errors.max() < TOLERANCE
        height, width = sample["orig_size"]
        in_file = dataset.labels[index].keypoints[..., :2].reshape(-1, 2) * (width, height)
        for label, original in zip(shoots.keypoints[..., :2].reshape(-1, 2), in_file):
            centre = marker_centre(image, label, window_radius(max(ratio_pad.ratio)))
            if centre is not None:  # back in the file's pixels, where evaluation scores
                back = letterbox_to_original(centre, ratio_pad)
                assert np.hypot(*(back - original)) < TOLERANCE / min(ratio_pad.ratio)


def test_loader_augmented_samples_keep_keypoints_on_their_markers(marker_dataset) -> None:
    config = AugmentConfig(degrees=20, translate=0.1, scale=0.2, shear=3, flipud=0.5,
                           fliplr=0.5, mosaic=0.5, hsv_h=0.0, hsv_s=0.0, hsv_v=0.0)
    dataset = TeaShootDataset(marker_dataset, "train", imgsz=96, augment=config, seed=0)
    errors = []
    for _ in range(3):
        for index in range(len(dataset)):
            errors.append(marker_errors(*unpack_sample(dataset[index]), 1.2))
    errors = np.concatenate(errors)
    assert len(errors) >= 20
    assert errors.max() < TOLERANCE


@pytest.mark.parametrize("method", [m for m in METHODS if m != "salt_pepper"])
def test_offline_augmentations_keep_keypoints_on_their_markers(method) -> None:
    image, shoots = marker_scene(120, 100, seed=6)
    result = augment_image(image, shoots, method, np.random.default_rng(1))
    errors = marker_errors(result.image, result.shoots)
    assert len(errors) >= 10
    assert errors.max() < TOLERANCE


def test_salt_and_pepper_moves_neither_labels_nor_pixels() -> None:
    """Its dots would pull centroids, so the check is exact instead: labels unchanged, and
    every changed pixel is one of the dots (pure black or white), about ``amount`` of them."""
    image, shoots = marker_scene(120, 100, seed=6)
    result = augment_image(image, shoots, "salt_pepper", np.random.default_rng(1))
    assert np.array_equal(result.shoots.keypoints, shoots.keypoints)
    changed = np.any(result.image != image, axis=2)
    assert changed.mean() == pytest.approx(result.params["amount"], rel=0.2)
    assert set(map(tuple, result.image[changed])) <= {(0, 0, 0), (255, 255, 255)}
