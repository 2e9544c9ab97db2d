"""The one post-processing (predict, serve, val): NMS as torchvision's, grades, keypoint votes,
the mapping back to the image."""

import numpy as np
import pytest
import torch
from torchvision.ops import batched_nms, box_iou

from yolopc import schema
from yolopc.inference.postprocess import nms, postprocess_image, scale_to_original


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


def reference(predictions: np.ndarray, conf: float, iou: float, max_det: int = 300,
              agnostic: bool = True, fuse: float = 0.0) -> dict[str, np.ndarray]:
    """The same steps written with torchvision's NMS and box IoU, as a second opinion."""
    t = torch.from_numpy(predictions.astype(np.float32))
    class_conf, classes = t[:, 5:7].max(1)
    scores = t[:, 4] * class_conf
    keep = scores > conf
    boxes, scores, classes = t[keep, :4], scores[keep], classes[keep]
    keypoints = t[keep, 7:].reshape(-1, schema.NUM_KEYPOINTS, 3)
    groups = torch.zeros_like(classes) if agnostic else classes
    chosen = batched_nms(boxes, scores, groups, iou)[:max_det]
    kept = keypoints[chosen]
    if fuse > 0:
        weights = (box_iou(boxes[chosen], boxes) > fuse) * scores
        kept = torch.einsum("mn,nkc->mkc", weights / weights.sum(1, keepdim=True), keypoints)
    owned = torch.tensor(schema.CLASS_KEYPOINT_MASK)[classes[chosen]]
    return {"boxes": boxes[chosen].numpy(), "scores": scores[chosen].numpy(),
            "classes": classes[chosen].numpy(),
            "keypoints": (kept * owned.unsqueeze(-1)).numpy()}


@pytest.mark.parametrize(("seed", "agnostic", "fuse"),
                         [(0, True, 0.0), (1, False, 0.0), (2, True, 0.6), (3, False, 0.5)])
def test_same_shoots_as_torchvision_nms(seed, agnostic, fuse):
    predictions = random_predictions(np.random.default_rng(seed)).astype(np.float32)
    ours = postprocess_image(predictions, conf_threshold=0.1, iou_threshold=0.5, max_det=50,
                             agnostic=agnostic, fuse_keypoints=fuse)
    expected = reference(predictions, 0.1, 0.5, 50, agnostic, fuse)
    assert len(ours) == len(expected["scores"]) > 10
    np.testing.assert_allclose(ours.boxes, expected["boxes"], atol=1e-4)
    np.testing.assert_allclose(ours.scores, expected["scores"], atol=1e-6)
    np.testing.assert_array_equal(ours.classes, expected["classes"])
    np.testing.assert_allclose(ours.keypoints, expected["keypoints"], atol=1e-4)


def test_max_det_keeps_the_best_scored_shoots_of_the_full_answer():
    predictions = random_predictions(np.random.default_rng(4)).astype(np.float32)
    every = postprocess_image(predictions, 0.05, 0.5, max_det=1000, fuse_keypoints=0)
    first = postprocess_image(predictions, 0.05, 0.5, max_det=7, fuse_keypoints=0)
    assert len(every) > 7 and len(first) == 7
    np.testing.assert_array_equal(first.boxes, every.boxes[:7])


def test_nms_drops_overlaps_above_the_threshold_only():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 4], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    # IoU(0, 1) = 90/110 = 0.818; IoU(0, 2) = 40/100 = 0.4
    assert nms(boxes, scores, 0.5).tolist() == [0, 2, 3]
    assert nms(boxes, scores, 0.85).tolist() == [0, 1, 2, 3]
    assert nms(boxes, scores, 0.3).tolist() == [0, 3]


def test_per_class_nms_keeps_both_grades_and_bud1_loses_its_leaf2_slots():
    k = schema.NUM_KEYPOINTS
    rows = []
    for class_id in (0, 1):
        class_scores = [0.9, 0.1] if class_id == 0 else [0.1, 0.9]
        rows.append([10, 10, 50, 90, 0.9, *class_scores, *([30, 40, 0.8] * k)])
    shoots = postprocess_image(np.array(rows, np.float32), 0.25, 0.45, agnostic=False)
    assert sorted(shoots.classes.tolist()) == [0, 1]
    bud1 = shoots.keypoints[shoots.classes == 0][0]
    absent = [schema.KEYPOINT_INDEX["leaf2_top"], schema.KEYPOINT_INDEX["leaf2_base"]]
    assert (bud1[absent] == 0).all() and (bud1[[0, 1, 3, 5]] != 0).all()


def test_scale_back_inverts_the_letterbox_and_clips_boxes():
    shoots = postprocess_image(np.array([[5, 30, 70, 90, 0.9, 0.1, 0.9, *([20, 50, 0.9] * 6)]],
                                        np.float32))
    mapped = scale_to_original(shoots, ratio=(0.5, 0.5), pad=(0.0, 16.0), width=120,
                               height=100)
    np.testing.assert_allclose(mapped.boxes[0], [10, 28, 120, 100])  # x2 140 -> clipped to 120
    np.testing.assert_allclose(mapped.keypoints[0, :, :2], [[40, 68]] * 6)


def test_one_shoot_gets_one_grade_by_default():
    """A Bud1 box and a Bud2 box on the same shoot: the better score keeps the shoot and its
    grade; a Bud1 elsewhere stays."""
    k = schema.NUM_KEYPOINTS
    rows = np.array([[10, 10, 50, 90, 0.9, 0.2, 0.7, *([30, 40, 0.8] * k)],   # Bud2, 0.63
                     [12, 10, 50, 88, 0.9, 0.6, 0.1, *([31, 41, 0.8] * k)],   # Bud1, 0.54
                     [100, 10, 130, 60, 0.9, 0.8, 0.1, *([110, 30, 0.8] * k)]], np.float32)
    shoots = postprocess_image(rows, 0.25, 0.45)
    assert shoots.classes.tolist() == [0, 1]
    np.testing.assert_allclose(shoots.scores, [0.72, 0.63], atol=1e-6)
    np.testing.assert_allclose(shoots.boxes[1], [10, 10, 50, 90])
    within_grades = postprocess_image(rows, 0.25, 0.45, agnostic=False)
    assert sorted(within_grades.classes.tolist()) == [0, 0, 1]


def test_fused_keypoints_are_the_score_weighted_mean_of_the_overlapping_candidates():
    """Two overlapping candidates (scores 0.6 and 0.3, IoU 0.9) and a far one: the kept shoot's
    keypoints are (0.6 * a + 0.3 * b) / 0.9; the far candidate votes only for itself."""
    k = schema.NUM_KEYPOINTS
    rows = np.array([[0, 0, 10, 100, 1.0, 0.1, 0.6, *([3, 30, 0.9] * k)],
                     [0, 0, 10, 90, 1.0, 0.1, 0.3, *([6, 36, 0.6] * k)],
                     [50, 0, 60, 100, 1.0, 0.1, 0.5, *([55, 20, 0.5] * k)]], np.float32)
    for fuse in (0.5, 0.85):
        shoots = postprocess_image(rows, 0.1, 0.45, fuse_keypoints=fuse)
        assert shoots.classes.tolist() == [1, 1]
        np.testing.assert_allclose(shoots.keypoints[0], [[4, 32, 0.8]] * k, atol=1e-5)
        np.testing.assert_allclose(shoots.keypoints[1], [[55, 20, 0.5]] * k, atol=1e-5)
    alone = postprocess_image(rows, 0.1, 0.45, fuse_keypoints=0.95)  # IoU 0.9: no vote
    np.testing.assert_allclose(alone.keypoints[0], [[3, 30, 0.9]] * k, atol=1e-6)
    own = postprocess_image(rows, 0.1, 0.45, fuse_keypoints=0)
    np.testing.assert_allclose(own.keypoints, alone.keypoints)
    by_default = postprocess_image(rows, 0.1, 0.45)  # fusion at 0.65
    np.testing.assert_allclose(by_default.keypoints[0], [[4, 32, 0.8]] * k, atol=1e-5)
