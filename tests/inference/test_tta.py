"""Test-time flip: mirrored predictions come back in the input's own pixels."""

import numpy as np

from yolopc import schema
from yolopc.inference.postprocess import postprocess_image
from yolopc.inference.tta import FlipAugmented, unflip_rows

NC, K = schema.NUM_CLASSES, schema.NUM_KEYPOINTS


class MarkerBackend:
    """Finds one shoot around the brightest column of each image: a box 10 px wide and 40 px
    tall centred on it, keypoints on it at rows 10..60."""

    imgsz, num_classes = 64, NC

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, images: np.ndarray) -> np.ndarray:
        self.calls += 1
        rows = np.zeros((len(images), 1, 5 + NC + 3 * K), np.float32)
        for b, image in enumerate(images):
            x = float(image[0].sum(axis=0).argmax()) + 0.5  # the column's centre
            rows[b, 0, :5] = [x - 5, 12, x + 5, 52, 0.9]
            rows[b, 0, 5 + 1] = 1.0
            rows[b, 0, 5 + NC:] = np.array([[x, 10 + 10 * k, 1.0] for k in range(K)]).ravel()
        return rows


def test_unflip_mirrors_boxes_and_keypoints_and_keeps_scores():
    row = np.zeros((1, 1, 5 + NC + 3 * K), np.float32)
    row[0, 0, :7] = [10, 5, 30, 45, 0.8, 0.1, 0.7]
    row[0, 0, 7:] = np.array([[12 + k, 20 + k, 0.5] for k in range(K)]).ravel()
    back = unflip_rows(row, 100)
    np.testing.assert_allclose(back[0, 0, :7], [70, 5, 90, 45, 0.8, 0.1, 0.7])
    keypoints = back[0, 0, 7:].reshape(K, 3)
    np.testing.assert_allclose(keypoints[:, 0], 100 - 12 - np.arange(K))
    np.testing.assert_allclose(keypoints[:, 1:], [[20 + k, 0.5] for k in range(K)])
    np.testing.assert_allclose(unflip_rows(back, 100), row)


def test_the_mirrored_view_finds_the_same_shoot_in_the_same_place():
    images = np.zeros((2, 3, 64, 64), np.float32)
    images[0, :, :, 20] = 1.0
    images[1, :, :, 47] = 1.0
    backend = MarkerBackend()
    wrapped = FlipAugmented(backend)
    rows = wrapped(images)
    assert rows.shape == (2, 2, 5 + NC + 3 * K) and backend.calls == 2
    assert wrapped.imgsz == 64 and wrapped.num_classes == NC
    np.testing.assert_allclose(rows[:, 1], rows[:, 0], atol=1e-5)  # both views agree
    shoots = postprocess_image(rows[0], 0.25, 0.45, fuse_keypoints=0.5)
    assert len(shoots) == 1
    np.testing.assert_allclose(shoots.boxes[0], [15.5, 12, 25.5, 52])
    np.testing.assert_allclose(shoots.keypoints[0, :, 0], 20.5)
