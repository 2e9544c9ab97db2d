"""Tests of the image pose of a shoot: overall angle, leaf spreads, lengths, missing points."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pose_builders import keypoints

from yolopc import schema
from yolopc.pose.geometry import (
    angle_between_deg,
    segment_length,
    shoot_pose,
    signed_angle_from_up_deg,
    usable_keypoints,
)

BUD1, BUD2 = schema.CLASS_IDS["Bud1"], schema.CLASS_IDS["Bud2"]
BUD1_LINES = {"bud_line", "leaf1_line", "stem_to_picking_point", "overall_pose_line"}
BUD2_LINES = BUD1_LINES | {"leaf2_line", "stem_between_leaves"}



def overall(bud_top: tuple[float, float], picking_point: tuple[float, float] = (100.0, 200.0)):
    return shoot_pose(BUD1, keypoints(bud_top=bud_top, picking_point=picking_point))[
        "overall_angle_deg"]


# A Bud2 worked out by hand: the bud points straight up from leaf1_base, the first leaf straight
# right (spread 90), the second leaf up-left at 45 degrees from the bud direction.
BUD2_POINTS = {
    "bud_top": (100.0, 50.0), "leaf1_top": (150.0, 100.0), "leaf1_base": (100.0, 100.0),
    "leaf2_base": (100.0, 150.0), "leaf2_top": (50.0, 100.0), "picking_point": (100.0, 200.0),
}


def test_overall_angle_of_hand_built_shoots() -> None:
    assert overall((100.0, 100.0)) == 0.0  # upright
    assert overall((0.0, 100.0)) == -45.0  # 45 degrees to the left
    lean = math.radians(30.0)
    assert overall((100.0 + 80 * math.sin(lean), 200.0 - 80 * math.cos(lean))) == 30.0
    assert overall((200.0, 200.0)) == 90.0  # horizontal, tip to the right
    assert overall((0.0, 200.0)) == -90.0
    assert overall((100.0, 300.0)) == 180.0  # upside down
    assert overall((100.0 - 1e-7, 300.0)) == 180.0  # rounds to -180: reported as 180
    assert overall((90.0, 300.0)) == pytest.approx(-180.0 + math.degrees(math.atan(0.1)), abs=0.01)


def test_signed_angle_helper_range_and_degenerate() -> None:
    assert signed_angle_from_up_deg((0.0, 0.0), (-0.0, 1.0)) == 180.0  # -0.0 x: not -180
    assert signed_angle_from_up_deg((5.0, 5.0), (6.0, 4.0)) == pytest.approx(45.0)
    assert signed_angle_from_up_deg((5.0, 5.0), (5.0, 5.0)) is None
    assert signed_angle_from_up_deg((5.0, 5.0), (np.nan, 1.0)) is None


def test_angle_between_is_unsigned_and_accurate() -> None:
    assert angle_between_deg((0.0, -1.0), (1.0, 0.0)) == pytest.approx(90.0)
    assert angle_between_deg((0.0, -1.0), (-1.0, 0.0)) == pytest.approx(90.0)
    assert angle_between_deg((1.0, 0.0), (-3.0, 0.0)) == pytest.approx(180.0)
    assert angle_between_deg((1.0, 0.0, 0.0), (1.0, 1.0, 0.0)) == pytest.approx(45.0)
    assert angle_between_deg((1.0, 0.0), (1.0, 1e-8)) == pytest.approx(math.degrees(1e-8))
    assert angle_between_deg((0.0, 0.0), (1.0, 0.0)) is None
    assert angle_between_deg((np.inf, 0.0), (1.0, 0.0)) is None
    with pytest.raises(ValueError):
        angle_between_deg((1.0, 0.0), (1.0, 0.0, 0.0))


def test_bud2_spreads_and_lengths_by_hand() -> None:
    pose = shoot_pose(BUD2, keypoints(**BUD2_POINTS))
    assert pose["overall_angle_deg"] == 0.0
    assert pose["leaf1_spread_deg"] == 90.0
    assert pose["leaf2_spread_deg"] == 45.0
    assert pose["lengths_px"] == {
        "bud_line": 50.0, "leaf1_line": 50.0, "leaf2_line": round(50 * math.sqrt(2), 3),
        "stem_between_leaves": 50.0, "stem_to_picking_point": 50.0, "overall_pose_line": 150.0,
    }
    assert pose["missing_keypoints"] == []
    assert list(pose) == ["overall_angle_deg", "leaf1_spread_deg", "leaf2_spread_deg",
                          "lengths_px", "missing_keypoints"]


def test_output_is_plain_json() -> None:
    pose = shoot_pose(np.int64(BUD2), keypoints(**BUD2_POINTS).astype(np.float32))
    values = [pose["overall_angle_deg"], pose["leaf1_spread_deg"], *pose["lengths_px"].values()]
    assert all(type(value) is float for value in values)
    assert json.loads(json.dumps(pose)) == pose


def test_bud1_ignores_leaf2_slots_even_when_filled() -> None:
    pose = shoot_pose(BUD1, keypoints(**BUD2_POINTS))  # leaf2 slots hold confident values
    assert "leaf2_spread_deg" not in pose
    assert set(pose["lengths_px"]) == BUD1_LINES
    assert pose["leaf1_spread_deg"] == 90.0
    # Bud1's stem runs from leaf1_base straight to the picking point.
    assert pose["lengths_px"]["stem_to_picking_point"] == 100.0
    bud1_only = {k: v for k, v in BUD2_POINTS.items() if not k.startswith("leaf2")}
    assert shoot_pose(BUD1, keypoints(**bud1_only)) == pose
    assert pose["missing_keypoints"] == []
    assert usable_keypoints(BUD1, keypoints(**BUD2_POINTS)).tolist() == [
        True, True, False, True, False, True]


def test_low_confidence_keypoint_nulls_only_what_needs_it() -> None:
    pose = shoot_pose(BUD2, keypoints(conf={"leaf1_top": 0.3}, **BUD2_POINTS))
    assert pose["leaf1_spread_deg"] is None
    assert pose["lengths_px"]["leaf1_line"] is None
    assert pose["leaf2_spread_deg"] == 45.0
    assert pose["overall_angle_deg"] == 0.0
    assert pose["lengths_px"]["bud_line"] == 50.0
    assert pose["missing_keypoints"] == ["leaf1_top"]
    # the threshold is a parameter, and a confidence equal to it is usable
    assert shoot_pose(BUD2, keypoints(conf={"leaf1_top": 0.3}, **BUD2_POINTS),
                      kpt_conf=0.3)["leaf1_spread_deg"] == 90.0

    no_base = shoot_pose(BUD2, keypoints(conf={"leaf1_base": 0.1}, **BUD2_POINTS))
    assert no_base["leaf1_spread_deg"] is None and no_base["leaf2_spread_deg"] is None
    assert no_base["lengths_px"]["stem_between_leaves"] is None
    assert no_base["lengths_px"]["leaf2_line"] == pytest.approx(70.711)
    assert no_base["overall_angle_deg"] == 0.0

    no_pick = shoot_pose(BUD2, keypoints(conf={"picking_point": 0.49}, **BUD2_POINTS))
    assert no_pick["overall_angle_deg"] is None
    assert no_pick["lengths_px"]["overall_pose_line"] is None
    assert no_pick["lengths_px"]["stem_to_picking_point"] is None
    assert no_pick["missing_keypoints"] == ["picking_point"]


def test_coincident_points_give_none_angle_and_zero_length() -> None:
    points = dict(BUD2_POINTS, bud_top=BUD2_POINTS["leaf1_base"])
    pose = shoot_pose(BUD2, keypoints(**points))
    assert pose["leaf1_spread_deg"] is None and pose["leaf2_spread_deg"] is None
    assert pose["lengths_px"]["bud_line"] == 0.0
    pose = shoot_pose(BUD1, keypoints(**dict(points, bud_top=BUD2_POINTS["picking_point"])))
    assert pose["overall_angle_deg"] is None
    assert pose["lengths_px"]["overall_pose_line"] == 0.0
    assert segment_length((1.0, 2.0), (1.0, 2.0)) == 0.0


def test_nan_coordinates_are_missing() -> None:
    array = keypoints(**BUD2_POINTS)
    array[schema.KEYPOINT_INDEX["bud_top"], 0] = np.nan
    array[schema.KEYPOINT_INDEX["leaf2_top"], 1] = np.inf
    pose = shoot_pose(BUD2, array)
    assert pose["missing_keypoints"] == ["bud_top", "leaf2_top"]
    assert pose["overall_angle_deg"] is None and pose["leaf1_spread_deg"] is None
    assert pose["lengths_px"]["bud_line"] is None and pose["lengths_px"]["leaf2_line"] is None
    assert pose["lengths_px"]["leaf1_line"] == 50.0
    empty = shoot_pose(BUD1, keypoints())
    assert empty["missing_keypoints"] == list(schema.CLASS_KEYPOINTS["Bud1"])
    assert all(value is None for value in empty["lengths_px"].values())


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="shape"):
        shoot_pose(BUD1, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="class_id"):
        shoot_pose(2, keypoints(**BUD2_POINTS))
    with pytest.raises(ValueError, match="class_id"):
        usable_keypoints(True, keypoints())
