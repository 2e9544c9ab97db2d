"""Tests of 3D pose: pinhole back-projection with a depth window (its nearest surface, or the
median of all of it), and whole shoots."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pose_builders import keypoints

from yolopc import schema
from yolopc.data.synth import camera_intrinsics, generate_scene
from yolopc.pose.depth import back_project, back_project_points, shoot_3d

BUD1, BUD2 = schema.CLASS_IDS["Bud1"], schema.CLASS_IDS["Bud2"]
WIDTH, HEIGHT = 320, 240
CAMERA = {"fx": 400.0, "fy": 500.0, "cx": 160.0, "cy": 120.0}
SQUARE = {"fx": 500.0, "fy": 500.0, "cx": 160.0, "cy": 120.0, "width": WIDTH, "height": HEIGHT}


def flat(depth: float = 1000.0, dtype: type = np.uint16) -> np.ndarray:
    return np.full((HEIGHT, WIDTH), depth, dtype)



def test_constant_depth_gives_exact_pinhole_point() -> None:
    point, reason = back_project(200.5, 60.25, flat(), CAMERA)
    assert reason is None
    assert point == pytest.approx([40.5 * 1000 / 400, -59.75 * 1000 / 500, 1000.0], abs=1e-9)
    assert all(type(value) is float for value in point)
    corner, _ = back_project(0.0, 0.0, flat(800.0, np.float32), CAMERA, window=1)
    assert corner == pytest.approx([-160 * 800 / 400, -120 * 800 / 500, 800.0])


def test_many_points_match_one_by_one_and_mark_missing_depth_with_nan() -> None:
    depth = flat(1000.0, np.float32)
    depth[0:10, 0:10] = 0.0  # no reading around the top-left corner
    points = np.array([[200.5, 60.25], [2.0, 2.0], [-1.0, 5.0], [np.nan, 3.0], [10.5, 20.5]])
    projected = back_project_points(points, depth, CAMERA)
    assert projected.shape == (5, 3)
    assert projected[0] == pytest.approx([40.5 * 1000 / 400, -59.75 * 1000 / 500, 1000.0])
    assert np.isnan(projected[1:4]).all()  # no valid depth, outside, not finite
    single, _ = back_project(10.5, 20.5, depth, CAMERA)
    assert projected[4] == pytest.approx(single)
    assert back_project_points(np.zeros((0, 2)), depth, CAMERA).shape == (0, 3)


def test_window_median_ignores_zeros_and_nan() -> None:
    depth = flat(0.0, np.float32)  # all invalid...
    depth[48:53, 98:103] = np.nan  # ...the 5x5 window around pixel (col 100, row 50) too
    depth[48, 98], depth[50, 100], depth[52, 102] = 600.0, 500.0, 700.0
    depth[53, 100] = 10.0  # just outside the window: not counted
    median = {"surface": "median"}
    point, reason = back_project(100.9, 50.1, depth, CAMERA, window=5, **median)
    assert reason is None and point[2] == 600.0
    assert point[:2] == pytest.approx([(100.9 - 160) * 600 / 400, (50.1 - 120) * 600 / 500])
    one, _ = back_project(100.9, 50.1, depth, CAMERA, window=1, **median)
    assert one[2] == 500.0  # window 1: the pixel containing (u, v) only
    wide, _ = back_project(100.9, 50.1, depth, CAMERA, window=7, **median)
    assert wide[2] == 550.0  # median of 10, 500, 600, 700

    ints = flat(0)
    ints[0:2, 0:3] = [[900, 0, 300], [0, 400, 0]]
    corner, _ = back_project(0.2, 0.2, ints, CAMERA, window=5, **median)  # clipped to the corner
    assert corner[2] == 400.0


def stem_in_front(noise_mm: float = 0.0) -> np.ndarray:
    """Leaves at 550 mm behind a vertical stem 4 px wide (columns 100-103) at about 400 mm."""
    depth = flat(550.0, np.float32)
    rng = np.random.default_rng(0)
    depth[:, 100:104] = 400.0 + rng.uniform(-noise_mm, noise_mm, (HEIGHT, 4))
    return depth


def test_nearest_surface_reads_the_stem_beside_a_point_that_misses_it() -> None:
    depth = stem_in_front()
    for u in (101.5, 96.5, 108.5):  # on the stem, 4 px left of it, 5 px right of it
        point, reason = back_project(u, 60.0, depth, CAMERA)
        assert reason is None and point[2] == 400.0
        assert point[0] == pytest.approx((u - 160) * 400 / 400)
    # the median of the whole window reads the leaves behind the stem
    assert back_project(96.5, 60.0, depth, CAMERA, surface="median")[0][2] == 550.0
    assert back_project(96.5, 60.0, depth, CAMERA, window=5)[0][2] == 550.0  # stem outside
    noisy = stem_in_front(noise_mm=5.0)  # a noisy stem is one surface: its median
    z = back_project(96.5, 60.0, noisy, CAMERA)[0][2]
    assert abs(z - 400.0) < 1.5


def test_nearest_surface_ignores_one_or_two_stray_near_readings() -> None:
    depth = stem_in_front()
    depth[60, 95], depth[61, 94] = 80.0, 90.0  # "flying pixels" at the stem's edge
    assert back_project(96.5, 60.0, depth, CAMERA)[0][2] == 400.0
    depth[59, 93] = 85.0  # three make a surface
    assert back_project(96.5, 60.0, depth, CAMERA)[0][2] == 85.0
    with pytest.raises(ValueError, match="surface"):
        back_project(96.5, 60.0, depth, CAMERA, surface="mean")


def test_no_valid_depth_or_outside_gives_reason() -> None:
    depth = flat(1000.0, np.float64)
    depth[40:60, 90:110] = 0.0
    depth[45:55, 95:105] = np.nan
    assert back_project(100.0, 50.0, depth, CAMERA, window=5) == (
        None, "no valid depth in the 5x5 window")
    assert back_project(100.0, 50.0, depth, CAMERA, window=3) == (
        None, "no valid depth in the 3x3 window")
    for u, v in [(-0.5, 10.0), (320.0, 10.0), (10.0, 240.0), (10.0, -1e-9)]:
        assert back_project(u, v, depth, CAMERA) == (None, "outside the depth map")
    assert back_project(319.99, 239.99, depth, CAMERA)[1] is None
    assert back_project(np.nan, 10.0, depth, CAMERA)[0] is None


def test_camera_checks() -> None:
    with pytest.raises(ValueError, match="640x480.*320x240"):
        back_project(10.0, 10.0, flat(), dict(CAMERA, width=640, height=480))
    with pytest.raises(ValueError, match="320x240"):
        shoot_3d(BUD1, keypoints(), flat(), dict(CAMERA, width=240, height=320))
    assert back_project(10.0, 10.0, flat(), dict(CAMERA, width=320, height=240))[1] is None
    with pytest.raises(ValueError, match="fx"):
        back_project(10.0, 10.0, flat(), {"fy": 1.0, "cx": 0.0, "cy": 0.0})
    with pytest.raises(ValueError, match="depth_unit"):
        back_project(10.0, 10.0, flat(), dict(CAMERA, depth_unit="inch"))
    with pytest.raises(ValueError, match="window"):
        back_project(10.0, 10.0, flat(), CAMERA, window=4)
    with pytest.raises(ValueError, match="depth map"):
        back_project(10.0, 10.0, np.zeros((4, 4, 3)), CAMERA)


def test_depth_in_metres_is_scaled_to_mm() -> None:
    point, _ = back_project(260.0, 120.0, flat(0.5, np.float32), dict(CAMERA, depth_unit="m"))
    assert point == pytest.approx([100 * 500 / 400, 0.0, 500.0])


def test_upright_shoot_in_a_fronto_parallel_plane() -> None:
    points = {"bud_top": (160.0, 20.0), "leaf1_top": (200.0, 60.0),
              "leaf1_base": (160.0, 60.0), "picking_point": (160.0, 120.0)}
    result = shoot_3d(BUD1, keypoints(**points), flat(1000), SQUARE)
    assert result["overall_angle_3d_deg"] == 0.0
    assert result["overall_vector_mm"] == pytest.approx([0.0, -200.0, 0.0])
    assert result["picking_point_3d_mm"] == pytest.approx([0.0, 0.0, 1000.0])
    assert result["keypoints_mm"]["bud_top"] == pytest.approx([0.0, -200.0, 1000.0])
    assert result["lengths_mm"] == pytest.approx({
        "bud_line": 80.0, "leaf1_line": 80.0, "stem_to_picking_point": 120.0,
        "overall_pose_line": 200.0})
    assert set(result["keypoints_mm"]) == set(schema.CLASS_KEYPOINTS["Bud1"])
    assert result["reasons"] == {}
    assert json.loads(json.dumps(result)) == result


def test_leaning_shoot_and_gravity() -> None:
    lean = math.radians(30.0)
    tip = (160.0 + 100 * math.sin(lean), 120.0 - 100 * math.cos(lean))
    kpts = keypoints(bud_top=tip, picking_point=(160.0, 120.0))
    assert shoot_3d(BUD1, kpts, flat(), SQUARE)["overall_angle_3d_deg"] == 30.0
    assert shoot_3d(BUD1, kpts, flat(), SQUARE, gravity=(0.0, 9.81, 0.0))[
        "overall_angle_3d_deg"] == 30.0
    # gravity pointing away from the camera: up is towards it, square to the image plane
    assert shoot_3d(BUD1, kpts, flat(), SQUARE, gravity=(0, 0, 1))["overall_angle_3d_deg"] == 90.0
    left = keypoints(bud_top=(60.0, 120.0), picking_point=(160.0, 120.0))
    assert shoot_3d(BUD1, left, flat(), SQUARE, gravity=(2, 0, 0))["overall_angle_3d_deg"] == 0.0
    assert shoot_3d(BUD1, left, flat(), SQUARE, gravity=(-1, 0, 0))[
        "overall_angle_3d_deg"] == 180.0
    # a shoot standing up towards the camera: picking point far, tip nearer, same pixel column
    depth = flat(1000)
    depth[:100] = 900
    rising = keypoints(bud_top=(160.0, 50.0), picking_point=(160.0, 120.0))
    result = shoot_3d(BUD1, rising, depth, SQUARE, window=1)
    dy, dz = -70 * 900 / 500, -100.0
    assert result["overall_vector_mm"] == pytest.approx([0.0, dy, dz], abs=1e-3)
    assert result["overall_angle_3d_deg"] == pytest.approx(
        math.degrees(math.atan2(-dz, -dy)), abs=0.01)
    for bad in [(0, 0, 0), (1, 0), (np.nan, 1, 0)]:
        with pytest.raises(ValueError, match="gravity"):
            shoot_3d(BUD1, kpts, flat(), SQUARE, gravity=bad)


def test_unusable_keypoints_are_never_back_projected() -> None:
    depth = flat(1000)
    depth[100:110, 100:110] = 0
    points = {"bud_top": (160.0, 20.0), "leaf1_top": (105.0, 105.0), "leaf2_top": (500.0, 60.0),
              "leaf1_base": (160.0, 60.0), "picking_point": (160.0, 120.0)}
    kpts = keypoints(conf={"leaf2_top": 0.2}, **points)
    kpts[schema.KEYPOINT_INDEX["bud_top"], 1] = np.nan
    result = shoot_3d(BUD2, kpts, depth, SQUARE, window=3)
    assert result["reasons"] == {
        "bud_top": "keypoint position is not finite",
        "leaf1_top": "no valid depth in the 3x3 window",
        "leaf2_top": "below keypoint confidence",  # outside the map too, but never looked up
        "leaf2_base": "below keypoint confidence",
    }
    assert [name for name, p in result["keypoints_mm"].items() if p is not None] == [
        "leaf1_base", "picking_point"]
    assert list(result["keypoints_mm"]) == list(schema.KEYPOINT_NAMES)
    assert result["overall_vector_mm"] is None and result["overall_angle_3d_deg"] is None
    assert result["lengths_mm"]["leaf1_line"] is None
    assert result["lengths_mm"]["stem_to_picking_point"] is None  # leaf2_base is missing
    bud1 = shoot_3d(BUD1, kpts, depth, SQUARE, window=3)  # Bud1 owns neither leaf2 slot
    assert set(bud1["reasons"]) == {"bud_top", "leaf1_top"}
    assert bud1["lengths_mm"]["stem_to_picking_point"] == pytest.approx(120.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_synthetic_scene_keypoints_land_at_their_shoot_depth(seed: int) -> None:
    scene = generate_scene(0, seed, (WIDTH, HEIGHT))
    camera = camera_intrinsics((WIDTH, HEIGHT))
    fx, fy, cx, cy = (camera[key] for key in ("fx", "fy", "cx", "cy"))
    checked = 0
    for shoot_id, shoot in enumerate(scene.shoots, start=1):
        kpts = keypoints(**{name: (x, y) for name, (x, y, _) in shoot.keypoints.items()})
        class_id = schema.CLASS_IDS[shoot.class_name]
        single = shoot_3d(class_id, kpts, scene.depth, camera, window=1)
        wide = shoot_3d(class_id, kpts, scene.depth, camera, window=5)
        assert single["picking_point_3d_mm"] == single["keypoints_mm"]["picking_point"]
        for name, (x, y, occluded) in shoot.keypoints.items():
            row, col = math.floor(y), math.floor(x)
            point = single["keypoints_mm"][name]
            if occluded:  # something nearer covers the keypoint's pixel
                assert point[2] < shoot.depth_mm
                continue
            assert scene.ids[row, col] == shoot_id
            z = shoot.depth_mm
            assert point[2] == pytest.approx(z, abs=1.0)
            assert point[:2] == pytest.approx([(x - cx) * z / fx, (y - cy) * z / fy],
                                              rel=0.01, abs=0.01)
            if np.all(scene.ids[max(0, row - 2):row + 3, max(0, col - 2):col + 3] == shoot_id):
                assert wide["keypoints_mm"][name] == pytest.approx(point, abs=1e-3)
            checked += 1
        ends = [shoot.keypoints[name][2] for name in ("picking_point", "bud_top")]
        if not any(ends):  # both ends visible: the overall line has its real length
            assert single["lengths_mm"]["overall_pose_line"] == pytest.approx(
                shoot.length_mm, rel=0.01)
    assert checked >= 6


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_picking_point_beside_its_stem_still_reads_the_shoot(seed: int) -> None:
    """4 px to either side of the true picking point (the stem is 3-5 px wide at this size),
    the default read finds the shoot's depth wherever nothing nearer is in the window; the
    median of the whole window reads the bush behind it for some of them."""
    scene = generate_scene(0, seed, (WIDTH, HEIGHT))
    camera = camera_intrinsics((WIDTH, HEIGHT))
    half = 15 // 2
    checked = behind = 0
    for shoot_id, shoot in enumerate(scene.shoots, start=1):
        x, y, occluded = shoot.keypoints["picking_point"]
        if occluded:
            continue
        for dx in (-4.0, 4.0):
            u = x + dx
            row, col = math.floor(y), math.floor(u)
            ids = scene.ids[max(0, row - half):row + half + 1, max(0, col - half):col + half + 1]
            if not 0 <= col < WIDTH or np.any((ids != 0) & (ids != shoot_id)):
                continue  # another shoot or an occluder is in the window: it may be nearer
            point, reason = back_project(u, y, scene.depth, camera)
            assert reason is None and point[2] == pytest.approx(shoot.depth_mm, abs=1.0)
            median, _ = back_project(u, y, scene.depth, camera, surface="median")
            behind += median[2] > shoot.depth_mm + 20.0
            checked += 1
    assert checked >= 4 and behind >= 1
