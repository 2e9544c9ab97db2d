"""The numpy post-processing keeps exactly what the torch one (used in evaluation) keeps."""

import numpy as np
import pytest
import torch

from yolopc import schema
from yolopc.inference.nms import nms, postprocess_image, scale_shoots
from yolopc.inference.postprocess import postprocess


def random_predictions(rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """(N, 5 + C + 3K) decoded predictions with many overlapping boxes of both classes."""
    centres = rng.uniform(20, 200, (n, 2))
    sizes = rng.uniform(5, 60, (n, 2))
    boxes = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)
    objectness = rng.uniform(0, 1, (n, 1))
    classes = rng.uniform(0, 1, (n, schema.NUM_CLASSES))
    keypoints = np.concatenate([rng.uniform(0, 220, (n, schema.NUM_KEYPOINTS, 2)),
                                rng.uniform(0, 1, (n, schema.NUM_KEYPOINTS, 1))], axis=2)
    return np.concatenate([boxes, objectness, classes, keypoints.reshape(n, -1)], axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_same_shoots_as_the_torch_postprocess(seed):
    predictions = random_predictions(np.random.default_rng(seed)).astype(np.float32)
    ours = postprocess_image(predictions, conf_threshold=0.1, iou_threshold=0.5, max_det=50)
    t = torch.from_numpy(predictions)[None]
    k = schema.NUM_KEYPOINTS
    decoded = {"boxes": t[..., :4], "objectness": t[..., 4], "class_scores": t[..., 5:7],
               "keypoints": t[..., 7:].reshape(1, -1, k, 3)}
    reference = postprocess(decoded, conf_threshold=0.1, iou_threshold=0.5, max_det=50)[0]
    assert len(ours) == len(reference) > 10
    np.testing.assert_allclose(ours.boxes, reference.boxes.numpy(), atol=1e-4)
    np.testing.assert_allclose(ours.scores, reference.scores.numpy(), atol=1e-6)
    np.testing.assert_array_equal(ours.classes, reference.classes.numpy())
    np.testing.assert_allclose(ours.keypoints, reference.keypoints.numpy(), atol=1e-4)


def test_nms_drops_overlaps_above_the_threshold_only():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 4], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    # IoU(0, 1) = 90/110 = 0.818; IoU(0, 2) = 40/100 = 0.4
    assert nms(boxes, scores, 0.5).tolist() == [0, 2, 3]
    assert nms(boxes, scores, 0.85).tolist() == [0, 1, 2, 3]
    assert nms(boxes, scores, 0.3).tolist() == [0, 3]


def test_classes_do_not_suppress_each_other_and_bud1_loses_its_leaf2_slots():
    k = schema.NUM_KEYPOINTS
    rows = []
    for class_id in (0, 1):
        class_scores = [0.9, 0.1] if class_id == 0 else [0.1, 0.9]
        rows.append([10, 10, 50, 90, 0.9, *class_scores, *([30, 40, 0.8] * k)])
    shoots = postprocess_image(np.array(rows, np.float32), 0.25, 0.45)
    assert sorted(shoots.classes.tolist()) == [0, 1]
    bud1 = shoots.keypoints[shoots.classes == 0][0]
    absent = [schema.KEYPOINT_INDEX["leaf2_top"], schema.KEYPOINT_INDEX["leaf2_base"]]
    assert (bud1[absent] == 0).all() and (bud1[[0, 1, 3, 5]] != 0).all()


def test_scale_back_inverts_the_letterbox_and_clips_boxes():
    shoots = postprocess_image(np.array([[5, 30, 70, 90, 0.9, 0.1, 0.9, *([20, 50, 0.9] * 6)]],
                                        np.float32))
    mapped = scale_shoots(shoots, ratio=(0.5, 0.5), pad=(0.0, 16.0), width=120, height=100)
    np.testing.assert_allclose(mapped.boxes[0], [10, 28, 120, 100])  # x2 140 -> clipped to 120
    np.testing.assert_allclose(mapped.keypoints[0, :, :2], [[40, 68]] * 6)
