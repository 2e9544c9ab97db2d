"""The fixed tables of docs/design.md sections 2-4."""

import pytest

from yolopc import schema


def test_keypoint_order_is_fixed():
    assert schema.KEYPOINT_NAMES == ("bud_top", "leaf1_top", "leaf2_top", "leaf1_base",
                                     "leaf2_base", "picking_point")
    assert schema.LABELME_KEYPOINT_LABELS[2] == "Second leaf_top"
    assert schema.LABELME_KEYPOINT_LABELS[3] == "First leaf_bottom"


def test_bud1_owns_four_keypoints_and_bud2_six():
    assert schema.CLASS_KEYPOINT_MASK[0] == (True, True, False, True, False, True)
    assert all(schema.CLASS_KEYPOINT_MASK[1])


def test_flip_swaps_nothing():
    assert schema.FLIP_IDX == tuple(range(6))


def test_pose_lines_follow_table_5():
    bud1 = {line.name: (line.start, line.end) for line in schema.POSE_LINES["Bud1"]}
    bud2 = {line.name: (line.start, line.end) for line in schema.POSE_LINES["Bud2"]}
    assert bud1["stem_to_picking_point"] == ("leaf1_base", "picking_point")
    assert bud2["stem_to_picking_point"] == ("leaf2_base", "picking_point")
    assert bud2["stem_between_leaves"] == ("leaf1_base", "leaf2_base")
    assert "leaf2_line" not in bud1
    for lines in schema.POSE_LINES.values():
        for line in lines:
            assert line.colour in schema.COLOURS_RGB


@pytest.mark.parametrize("grey, expected", [(19.4, "out_of_range"), (20, "low"), (44.4, "low"),
                                            (45, "normal"), (121, "normal"), (122, "medium"),
                                            (167, "medium"), (168, "high"), (196, "high"),
                                            (197, "out_of_range")])
def test_lighting_bins_match_the_paper(grey, expected):
    assert schema.lighting_bin(grey) == expected


@pytest.mark.parametrize("fraction, expected", [(None, "unknown"), (0.0, "none"), (0.004, "none"),
                                                (0.01, "light"), (0.30, "light"),
                                                (0.31, "moderate"), (0.60, "moderate"),
                                                (0.61, "heavy")])
def test_occlusion_levels_match_the_paper(fraction, expected):
    assert schema.occlusion_level(fraction) == expected


def test_default_sigmas():
    assert schema.DEFAULT_EVAL_OKS_SIGMAS == (0.05,) * 6
    assert schema.DEFAULT_KPT_LOSS_SIGMAS == pytest.approx((1 / 6,) * 6)


def test_coco_skeleton_is_one_based():
    assert schema.coco_skeleton("Bud1")[0] == [1, 4]
    assert schema.coco_category_id(0) == 1 and schema.class_id_from_coco(2) == 1
