"""Geometric and photometric training transforms keep keypoints exact."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.data.transforms import (
    PAD_VALUE,
    AugmentConfig,
    apply_matrix,
    horizontal_flip,
    hsv_augment,
    letterbox,
    letterbox_to_original,
    mosaic,
    random_affine,
    resize_long_side,
    translation_matrix,
    vertical_flip,
    warp_affine,
)

# Where each keypoint sits inside a 40 x 80 shoot box, from its top-left corner.
OFFSETS = {
    "bud_top": (20, 5),
    "leaf1_top": (35, 30),
    "leaf2_top": (5, 40),
    "leaf1_base": (20, 50),
    "leaf2_base": (20, 62),
    "picking_point": (20, 75),
}
OCCLUDED_KEYPOINT = "leaf1_base"


def shoot_keypoints(class_name: str, x: float, y: float) -> np.ndarray:
    """(6, 3) keypoints of a shoot whose box starts at (x, y); one of them occluded."""
    keypoints = np.zeros((schema.NUM_KEYPOINTS, 3))
    for name in schema.CLASS_KEYPOINTS[class_name]:
        dx, dy = OFFSETS[name]
        visibility = schema.OCCLUDED if name == OCCLUDED_KEYPOINT else schema.VISIBLE
        keypoints[schema.KEYPOINT_INDEX[name]] = (x + dx, y + dy, visibility)
    return keypoints


def make_shoots(*placed: tuple[str, float, float]) -> Shoots:
    """Shoots from (class name, x, y) triples, each a 40 x 80 box."""
    return Shoots.stack(
        [schema.CLASS_IDS[name] for name, _, _ in placed],
        [[x, y, x + 40, y + 80] for _, x, y in placed],
        [shoot_keypoints(name, x, y) for name, x, y in placed],
        [None] * len(placed),
    )


def present(shoots: Shoots) -> np.ndarray:
    """(N, 6) bool: keypoints that are not absent."""
    return shoots.keypoints[..., 2] != schema.ABSENT


def not_owned(shoots: Shoots) -> np.ndarray:
    """(N, 6) bool: slots the shoot's class does not own."""
    return ~np.asarray([schema.CLASS_KEYPOINT_MASK[c] for c in shoots.classes], bool).reshape(
        -1, schema.NUM_KEYPOINTS
    )


def grey_image(width: int, height: int, level: int = 60) -> np.ndarray:
    return np.full((height, width, 3), level, np.uint8)


def apply_letterbox_to_point(xy: tuple[float, float], ratio_pad) -> np.ndarray:
    return np.asarray(xy) * ratio_pad.ratio + ratio_pad.pad


def test_letterbox_maps_back_to_original():
    shoots = make_shoots(("Bud1", 30, 20), ("Bud2", 200, 100))
    image, boxed, ratio_pad = letterbox(grey_image(300, 200), shoots, 128)

    assert image.shape == (128, 128, 3)
    back = letterbox_to_original(boxed.keypoints[..., :2], ratio_pad)
    mask = present(shoots)
    np.testing.assert_allclose(back[mask], shoots.keypoints[..., :2][mask], atol=1e-6)
    np.testing.assert_array_equal(boxed.keypoints[..., 2], shoots.keypoints[..., 2])
    boxes_back = letterbox_to_original(boxed.boxes.reshape(-1, 2, 2), ratio_pad).reshape(-1, 4)
    np.testing.assert_allclose(boxes_back, shoots.boxes, atol=1e-6)


def test_letterbox_keeps_aspect_and_pads_with_grey():
    original = grey_image(300, 150, level=0)
    original[60:80, 100:120] = 255
    image, _, ratio_pad = letterbox(original, Shoots(), 128)

    assert ratio_pad.ratio == pytest.approx((128 / 300, 64 / 150))
    assert ratio_pad.pad == (0.0, 32.0)
    assert (image[:32] == PAD_VALUE).all() and (image[96:] == PAD_VALUE).all()
    column, row = apply_letterbox_to_point((110, 70), ratio_pad)
    assert image[int(row), int(column)].min() > 200


def test_resize_long_side_scales_labels_with_the_image():
    shoots = make_shoots(("Bud2", 100, 100))
    image, resized, ratio = resize_long_side(grey_image(400, 300), shoots, 200)

    assert image.shape == (150, 200, 3)
    mask = present(shoots)
    np.testing.assert_allclose(
        resized.keypoints[..., :2][mask], shoots.keypoints[..., :2][mask] * ratio, atol=1e-9
    )


def test_random_affine_moves_keypoints_by_returned_matrix():
    shoots = make_shoots(("Bud1", 60, 40), ("Bud2", 110, 60))
    rng = np.random.default_rng(3)
    _, moved, matrix = random_affine(
        grey_image(256, 256), shoots, rng, degrees=20, translate=0.05, scale=0.2, shear=5
    )

    assert len(moved) == len(shoots)
    mask = present(moved)
    expected = apply_matrix(shoots.keypoints[..., :2], matrix)
    np.testing.assert_allclose(moved.keypoints[..., :2][mask], expected[mask], atol=1e-3)
    np.testing.assert_array_equal(moved.keypoints[..., 2], shoots.keypoints[..., 2])


def test_random_affine_moves_image_pixels_with_keypoints():
    """The centre of a bright blob in the image goes where the matrix sends its keypoint."""
    keypoint = np.array([80.5, 79.25])
    rows, columns = np.mgrid[0:160, 0:160] + 0.5  # pixel centres
    blob = np.exp(-((columns - keypoint[0]) ** 2 + (rows - keypoint[1]) ** 2) / (2 * 3.0**2))
    image = np.repeat((255 * blob).round().astype(np.uint8)[..., None], 3, axis=2)
    warped, _, matrix = random_affine(
        image, Shoots(), np.random.default_rng(7), degrees=30, translate=0.05, scale=0.3, shear=5
    )

    expected = apply_matrix(keypoint, matrix)
    x0, y0 = np.floor(expected).astype(int)
    window = np.s_[y0 - 12 : y0 + 13, x0 - 12 : x0 + 13]
    weight = warped[..., 0][window].astype(np.float64)
    centre = [(weight * columns[window]).sum(), (weight * rows[window]).sum()] / weight.sum()
    np.testing.assert_allclose(centre, expected, atol=0.02)


def test_random_affine_with_zero_ranges_is_identity():
    shoots = make_shoots(("Bud1", 10, 10))
    image = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    out, moved, matrix = random_affine(image, shoots, np.random.default_rng(0))

    np.testing.assert_allclose(matrix, np.eye(3))
    np.testing.assert_array_equal(out, image)
    np.testing.assert_allclose(moved.keypoints, shoots.keypoints)


def test_keypoint_pushed_out_of_frame_becomes_absent_others_keep_visibility():
    shoots = make_shoots(("Bud2", 100, 40))
    _, moved = warp_affine(grey_image(160, 160), shoots, translation_matrix(26, 0), (160, 160))

    assert len(moved) == 1, "the shoot is mostly inside the frame and is kept"
    pushed_out = schema.KEYPOINT_INDEX["leaf1_top"]  # x 135 -> 161, past the right edge
    np.testing.assert_array_equal(moved.keypoints[0, pushed_out], [0, 0, 0])
    others = [i for i in range(schema.NUM_KEYPOINTS) if i != pushed_out]
    np.testing.assert_array_equal(
        moved.keypoints[0, others, 2], shoots.keypoints[0, others, 2]
    )
    assert moved.boxes[0, 2] == 160, "the box is clipped to the frame"


def test_shoot_mostly_out_of_frame_is_dropped():
    shoots = make_shoots(("Bud1", 10, 40), ("Bud2", 100, 40))
    _, moved = warp_affine(grey_image(160, 160), shoots, translation_matrix(55, 0), (160, 160))

    np.testing.assert_array_equal(moved.classes, [schema.CLASS_IDS["Bud1"]])


def test_horizontal_flip_maps_x_to_width_minus_x():
    width = 200
    image = np.random.default_rng(1).integers(0, 255, (120, width, 3), dtype=np.uint8)
    shoots = make_shoots(("Bud1", 10, 20), ("Bud2", 130, 30))
    flipped_image, flipped = horizontal_flip(image, shoots)

    mask = present(shoots)
    np.testing.assert_allclose(
        flipped.keypoints[..., 0][mask], width - shoots.keypoints[..., 0][mask], atol=1e-9
    )
    np.testing.assert_allclose(flipped.keypoints[..., 1], shoots.keypoints[..., 1])
    np.testing.assert_array_equal(flipped.keypoints[..., 2], shoots.keypoints[..., 2])
    np.testing.assert_allclose(flipped.boxes[:, [0, 2]], width - shoots.boxes[:, [2, 0]])
    np.testing.assert_array_equal(flipped_image[:, 0], image[:, width - 1])
    _, twice = horizontal_flip(flipped_image, flipped)
    np.testing.assert_allclose(twice.keypoints, shoots.keypoints, atol=1e-9)


def test_vertical_flip_maps_y_to_height_minus_y():
    height = 120
    shoots = make_shoots(("Bud2", 50, 20))
    _, flipped = vertical_flip(grey_image(160, height), shoots)

    mask = present(shoots)
    np.testing.assert_allclose(
        flipped.keypoints[..., 1][mask], height - shoots.keypoints[..., 1][mask], atol=1e-9
    )
    np.testing.assert_allclose(flipped.boxes[:, [1, 3]], height - shoots.boxes[:, [3, 1]])


def _mosaic_of_bud1_and_bud2(seed: int) -> tuple[np.ndarray, Shoots]:
    rng = np.random.default_rng(seed)
    tiles = [
        (grey_image(128, 96), make_shoots(("Bud1", 10, 5), ("Bud2", 70, 10))),
        (grey_image(96, 128), make_shoots(("Bud2", 20, 30))),
        (grey_image(128, 128), make_shoots(("Bud1", 40, 40), ("Bud1", 85, 20))),
        (grey_image(128, 64), Shoots()),
    ]
    return mosaic(tiles, 128, rng, degrees=10, translate=0.1, scale=0.5, shear=2)


TRANSFORMS = {
    "letterbox": lambda image, shoots: letterbox(image, shoots, 128)[:2],
    "random_affine": lambda image, shoots: random_affine(
        image, shoots, np.random.default_rng(0), degrees=25, translate=0.1, scale=0.3, shear=5
    )[:2],
    "mosaic": lambda image, shoots: _mosaic_of_bud1_and_bud2(seed=2),
    "hsv_augment": lambda image, shoots: (
        hsv_augment(image, np.random.default_rng(0), 0.015, 0.7, 0.4),
        shoots,
    ),
    "horizontal_flip": horizontal_flip,
    "vertical_flip": vertical_flip,
}


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_bud1_absent_slots_stay_zero_through_every_transform(name):
    shoots = make_shoots(("Bud1", 40, 30), ("Bud2", 100, 40), ("Bud1", 150, 60))
    _, out = TRANSFORMS[name](grey_image(220, 180), shoots)

    assert (out.classes == schema.CLASS_IDS["Bud1"]).any()
    np.testing.assert_array_equal(out.keypoints[not_owned(out)], 0.0)
    np.testing.assert_array_equal(out.keypoints[~present(out)], 0.0)


def test_mosaic_keeps_every_keypoint_inside_its_box():
    total = 0
    for seed in range(25):
        image, shoots = _mosaic_of_bud1_and_bud2(seed)
        assert image.shape == (128, 128, 3)
        assert ((shoots.boxes >= 0) & (shoots.boxes <= 128)).all()
        for (x1, y1, x2, y2), keypoints in zip(shoots.boxes, shoots.keypoints):
            x, y, _ = keypoints[keypoints[:, 2] != schema.ABSENT].T
            assert ((x >= x1 - 1e-6) & (x <= x2 + 1e-6) & (y >= y1 - 1e-6) & (y <= y2 + 1e-6)).all()
        total += len(shoots)
    assert total > 25, "the mosaics keep most shoots"


def test_mosaic_of_images_without_shoots_has_no_shoots():
    tiles = [(grey_image(128, 96), Shoots()) for _ in range(4)]
    image, shoots = mosaic(tiles, 128, np.random.default_rng(0), degrees=10, scale=0.5)

    assert image.shape == (128, 128, 3)
    assert shoots.keypoints.shape == (0, schema.NUM_KEYPOINTS, 3) and shoots.boxes.shape == (0, 4)


def test_hsv_augment_changes_colours_and_keeps_size():
    image = np.random.default_rng(0).integers(30, 220, (64, 80, 3), dtype=np.uint8)
    out = hsv_augment(image, np.random.default_rng(5), 0.015, 0.7, 0.4)

    assert out.shape == image.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - image).mean() > 1


def test_hsv_augment_with_zero_gains_returns_the_image():
    image = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    assert hsv_augment(image, np.random.default_rng(0)) is image


def test_augment_config_defaults_and_off_switch():
    """The training defaults (YOLOv5's but a random scale of 0.75-1.25), and the same values
    that TrainConfig trains with."""
    from yolopc.config import TrainConfig

    config = AugmentConfig()
    assert (config.translate, config.scale, config.fliplr, config.flipud) == (0.1, 0.25, 0.5, 0.0)
    assert TrainConfig().augment == config
    assert (config.mosaic, config.hsv_h, config.hsv_s, config.hsv_v) == (1.0, 0.015, 0.7, 0.4)
    assert all(value == 0 for value in dataclasses.asdict(AugmentConfig.off()).values())
