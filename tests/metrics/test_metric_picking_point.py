"""The picking point's error: pixels of the original image, and millimetres in 3D with a depth
map, worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
from test_metric_cases import detections, scene, shoot

from yolopc.metrics import Evaluator, compute_metrics, format_metrics
from yolopc.metrics.keypoints import distance_summary

PICK = 5
CAMERA = {"fx": 500.0, "fy": 500.0, "cx": 160.0, "cy": 120.0}


def two_shoots_off_by_3_and_4_px():
    """A Bud1 whose predicted picking point is 3 px right, a Bud2 whose is 4 px down."""
    gt = scene(shoot(0, 10, 10), shoot(1, 150, 10))
    pred = detections(gt)
    pred.keypoints[0, PICK, :2] += (3, 0)
    pred.keypoints[1, PICK, :2] += (0, 4)
    return gt, pred


def test_picking_point_error_in_pixels_by_hand():
    gt, pred = two_shoots_off_by_3_and_4_px()
    metrics = compute_metrics([gt], [pred])
    # errors 3 and 4: median 3.5, p90 = 3 + 0.9 * (4 - 3), mean 3.5
    assert metrics["picking_point_px"] == pytest.approx(
        {"median": 3.5, "p90": 3.9, "mean": 3.5, "count": 2})
    assert metrics["per_class"]["Bud1"]["picking_point_px"] == pytest.approx(
        {"median": 3.0, "p90": 3.0, "mean": 3.0, "count": 1})
    assert metrics["per_class"]["Bud2"]["picking_point_px"]["median"] == pytest.approx(4.0)
    assert metrics["occlusion"]["unknown"]["picking_point_px"]["count"] == 2


def test_keypoint_confidence_never_hides_a_picking_point():
    gt, pred = two_shoots_off_by_3_and_4_px()
    pred.keypoints[..., 2] = 0.0
    assert compute_metrics([gt], [pred])["picking_point_px"]["count"] == 2


def test_unlabelled_picking_point_is_left_out():
    gt, pred = two_shoots_off_by_3_and_4_px()
    gt.keypoints[1, PICK] = 0.0  # the Bud2's picking point is not labelled
    assert compute_metrics([gt], [pred])["picking_point_px"] == pytest.approx(
        {"median": 3.0, "p90": 3.0, "mean": 3.0, "count": 1})


@pytest.mark.parametrize("depth, mm_per_px", [(500, 1.0), (1000, 2.0)])
def test_3d_error_is_the_lateral_offset_at_the_depth(depth, mm_per_px):
    # a flat scene at Z: one pixel is Z / f mm sideways, so 3 px -> 3 Z / f mm
    gt, pred = two_shoots_off_by_3_and_4_px()
    evaluator = Evaluator()
    evaluator.update(gt, pred, depth_mm=np.full((240, 320), depth, np.uint16), camera=CAMERA)
    metrics = evaluator.compute()
    expected = {"median": 3.5 * mm_per_px, "p90": 3.9 * mm_per_px, "mean": 3.5 * mm_per_px,
                "count": 2, "no_depth": 0}
    assert metrics["picking_point_mm"] == pytest.approx(expected)
    assert metrics["per_class"]["Bud2"]["picking_point_mm"]["median"] == pytest.approx(
        4 * mm_per_px)
    assert metrics["occlusion"]["unknown"]["picking_point_mm"]["count"] == 2


def test_a_point_without_valid_depth_is_counted_and_left_out():
    gt, pred = two_shoots_off_by_3_and_4_px()
    depth = np.full((240, 320), 500, np.uint16)
    x, y = pred.keypoints[1, PICK, :2].astype(int)
    depth[y - 7:y + 8, x - 7:x + 8] = 0  # no reading in the Bud2 prediction's 15 x 15 window
    evaluator = Evaluator()
    evaluator.update(gt, pred, depth_mm=depth, camera=CAMERA)
    mm = evaluator.compute()["picking_point_mm"]
    assert mm == pytest.approx({"median": 3.0, "p90": 3.0, "mean": 3.0, "count": 1,
                                "no_depth": 1})


def test_depth_in_metres_is_read_in_millimetres():
    gt, pred = two_shoots_off_by_3_and_4_px()
    evaluator = Evaluator()
    evaluator.update(gt, pred, depth_mm=np.full((240, 320), 0.5),
                     camera={**CAMERA, "depth_unit": "m"})
    assert evaluator.compute()["picking_point_mm"]["median"] == pytest.approx(3.5)


def test_images_without_depth_count_nowhere_in_mm():
    gt, pred = two_shoots_off_by_3_and_4_px()
    evaluator = Evaluator()
    evaluator.update(gt, pred, image_id=0, depth_mm=np.full((240, 320), 500), camera=CAMERA)
    evaluator.update(gt, pred, image_id=1)  # the same scene without a depth map
    metrics = evaluator.compute()
    assert metrics["picking_point_px"]["count"] == 4
    assert metrics["picking_point_mm"]["count"] == 2
    assert metrics["picking_point_mm"]["no_depth"] == 0


def test_without_any_depth_map_the_key_says_nothing_was_measured():
    gt, pred = two_shoots_off_by_3_and_4_px()
    metrics = compute_metrics([gt], [pred], lighting=["normal"])
    nothing = {"median": -1.0, "p90": -1.0, "mean": -1.0, "count": 0, "no_depth": 0}
    for scope in (metrics, metrics["per_class"]["Bud1"], metrics["lighting"]["normal"],
                  metrics["occlusion"]["unknown"]["per_class"]["Bud2"]):
        assert scope["picking_point_mm"] == nothing
    assert "mm median" not in format_metrics(metrics)


def test_depth_needs_its_camera_and_a_valid_one():
    gt, pred = two_shoots_off_by_3_and_4_px()
    with pytest.raises(ValueError, match="depth_mm and camera go together"):
        Evaluator().update(gt, pred, depth_mm=np.full((240, 320), 500))
    with pytest.raises(ValueError, match=r"image 'a'.*camera is 640x480"):
        Evaluator().update(gt, pred, "a", depth_mm=np.full((240, 320), 500),
                           camera={**CAMERA, "width": 640, "height": 480})


def test_printed_table_shows_pixels_and_millimetres():
    gt, pred = two_shoots_off_by_3_and_4_px()
    evaluator = Evaluator()
    evaluator.update(gt, pred, depth_mm=np.full((240, 320), 1000), camera=CAMERA)
    text = format_metrics(evaluator.compute())
    header = next(line for line in text.splitlines() if "px median" in line)
    assert header.split()[:8] == ["class", "px", "median", "px", "p90", "px", "n", "mm"]
    row = next(line for line in text.splitlines() if line.startswith("all ")
               and line.split()[1] == "3.5")
    assert row.split()[1:8] == ["3.5", "3.9", "2", "7.0", "7.8", "2", "0"]


def test_distance_summary_of_nothing_is_minus_one():
    assert distance_summary(np.array([np.nan])) == {"median": -1.0, "p90": -1.0, "mean": -1.0,
                                                    "count": 0}
