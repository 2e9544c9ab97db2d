"""Tests of the synthetic row videos: exact truth under camera motion, stable identities,
files a predictor finds, determinism, and shoots as large as in single scenes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from yolopc import schema
from yolopc.data.depth_maps import find_depth, read_depth
from yolopc.data.imageio import read_image
from yolopc.data.synth import camera_intrinsics, generate_scene
from yolopc.data.synth_video import (
    RowTruth,
    RowVideoOptions,
    brightness_gain,
    camera_path,
    draw_panorama,
    load_row_truth,
    make_row_video,
    panorama_size,
    render_frame,
    row_truth,
)

SIZE = (256, 192)
OPTIONS = RowVideoOptions(frames=8, size=SIZE, pan_px=24.0, seed=1)
SHAKEN = RowVideoOptions(frames=8, size=SIZE, pan_px=24.0, seed=1, jitter_px=2.0)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """OPTIONS written once, with the video, for the whole file."""
    out = tmp_path_factory.mktemp("row_video")
    return out, make_row_video(out, OPTIONS, video=True)


@pytest.fixture(scope="module")
def shaken() -> tuple:
    panorama = draw_panorama(SHAKEN)
    return panorama, row_truth(panorama, SHAKEN)


def _appearances(truth: RowTruth) -> dict[int, list[tuple[int, int]]]:
    """track id -> [(frame index, row in that frame's arrays)]."""
    found: dict[int, list[tuple[int, int]]] = {}
    for frame in truth.frames:
        for row, track_id in enumerate(frame.track_ids):
            found.setdefault(int(track_id), []).append((frame.frame, row))
    return found


def test_truth_moves_exactly_as_the_camera(shaken: tuple) -> None:
    _, truth = shaken
    pairs = 0
    for seen in _appearances(truth).values():
        whole = [(f, r) for f, r in seen if truth.frames[f].visible_fraction[r] == 1.0]
        for (fa, ra), (fb, rb) in zip(whole, whole[1:]):
            a, b = truth.frames[fa], truth.frames[fb]
            moved = np.array([b.camera_x - a.camera_x, b.camera_y - a.camera_y])
            ka, kb = a.shoots.keypoints[ra], b.shoots.keypoints[rb]
            labelled = ka[:, 2] > 0
            assert (kb[:, 2] == ka[:, 2]).all()
            assert (ka[labelled, :2] - kb[labelled, :2] == moved).all()
            assert (a.shoots.boxes[ra] - b.shoots.boxes[rb] == np.tile(moved, 2)).all()
            pairs += 1
    assert pairs >= 10
    shifts = {(f.camera_x - 24 * f.frame, f.camera_y) for f in truth.frames}
    assert len(shifts) > 1  # the shake moved the camera


def test_pixels_at_keypoints_are_the_panoramas(shaken: tuple) -> None:
    panorama, truth = shaken
    checked = 0
    for frame in truth.frames:
        corner = np.array([frame.camera_x, frame.camera_y], np.int64)
        image, depth = render_frame(panorama, SHAKEN, frame.frame, corner)
        x, y = corner
        assert np.array_equal(image, panorama.image[y:y + SIZE[1], x:x + SIZE[0]])
        assert np.array_equal(depth, panorama.depth[y:y + SIZE[1], x:x + SIZE[0]])
        for kx, ky, v in frame.shoots.keypoints.reshape(-1, 3):
            if v:
                col, row = math.floor(kx), math.floor(ky)
                assert (image[row, col] == panorama.image[row + y, col + x]).all()
                checked += 1
    assert checked >= 50


def test_every_shoot_keeps_one_identity(shaken: tuple) -> None:
    _, truth = shaken
    seen = _appearances(truth)
    assert sorted(seen) == list(range(1, len(truth.tracks) + 1))
    for track in truth.tracks:
        frames = [f for f, _ in seen[track.track_id]]
        assert (track.first_frame, track.last_frame, track.frames) == (
            frames[0], frames[-1], len(frames))
        for f, r in seen[track.track_id]:
            frame = truth.frames[f]
            assert frame.shoots.classes[r] == track.class_id
            assert schema.CLASS_NAMES[track.class_id] == track.grade
            whole = np.array(track.panorama_box) - [frame.camera_x, frame.camera_y] * 2
            clipped = whole.clip(0, [SIZE[0], SIZE[1]] * 2)
            assert (frame.shoots.boxes[r] == clipped).all()
    for frame in truth.frames:
        assert len(set(frame.track_ids.tolist())) == len(frame.track_ids)


def test_a_leaving_shoot_is_truncated_then_dropped(shaken: tuple) -> None:
    _, truth = shaken
    left = 0
    for track in truth.tracks:
        x1, y1, x2, y2 = track.panorama_box
        present = set()
        for frame in truth.frames:
            rows = np.flatnonzero(frame.track_ids == track.track_id)
            box = np.array([x1, y1, x2, y2]) - [frame.camera_x, frame.camera_y] * 2
            inside = (np.diff(box.clip(0, [SIZE[0], SIZE[1]] * 2).reshape(2, 2), axis=0).prod()
                      / np.diff(box.reshape(2, 2), axis=0).prod())
            assert len(rows) == (inside >= SHAKEN.min_visible)
            if len(rows):
                present.add(frame.frame)
                assert frame.visible_fraction[rows[0]] == pytest.approx(inside, abs=1e-4)
                touches = (box[:2] <= 0).any() or (box[2:] >= SIZE).any()
                assert frame.truncated[rows[0]] == touches
                assert touches or inside == 1
        cut = [f for f in present
               if truth.frames[f].truncated[truth.frames[f].track_ids == track.track_id][0]]
        if track.first_frame == 0 and track.last_frame < SHAKEN.frames - 1 and cut:
            assert max(cut) == track.last_frame  # cut at the left edge, then gone
            left += 1
    assert left >= 1


def test_a_truncated_shoot_loses_the_keypoints_outside_the_frame(shaken: tuple) -> None:
    _, truth = shaken
    for frame in truth.frames:
        keypoints = frame.shoots.keypoints
        inside = ((keypoints[..., 0] >= 0) & (keypoints[..., 0] < SIZE[0])
                  & (keypoints[..., 1] >= 0) & (keypoints[..., 1] < SIZE[1]))
        assert inside[keypoints[..., 2] > 0].all()
        assert (keypoints[keypoints[..., 2] == 0] == 0).all()
        for cls, kpts in zip(frame.shoots.classes, keypoints):
            owned = np.array(schema.CLASS_KEYPOINT_MASK[cls])
            assert (kpts[~owned] == 0).all()


def test_files_depth_maps_and_camera(written: tuple[Path, dict]) -> None:
    out, summary = written
    frames = sorted((out / "frames").glob("*.jpg"))
    assert [p.name for p in frames] == [f"{i:06d}.jpg" for i in range(OPTIONS.frames)]
    for path in frames:
        depth_path = find_depth(out / "frames", path)
        assert depth_path == out / "frames" / f"{path.stem}_depth.png"
        depth = read_depth(depth_path, SIZE)
        assert depth.dtype == np.uint16 and 300 < np.median(depth) < 1200
        assert read_image(path).shape == (SIZE[1], SIZE[0], 3)
    assert json.loads((out / "camera.json").read_text()) == camera_intrinsics(SIZE)
    truth = load_row_truth(out)
    assert summary["frames"] == OPTIONS.frames
    assert summary["shoots"] == len(truth.tracks) > 0
    assert summary["shoot_frames"] == sum(len(f.track_ids) for f in truth.frames)
    assert summary["panorama"] == list(panorama_size(OPTIONS))


def test_plain_frames_are_crops_of_the_panorama(written: tuple[Path, dict]) -> None:
    out, _ = written
    panorama = draw_panorama(OPTIONS)
    corners = camera_path(OPTIONS)
    for frame in (0, OPTIONS.frames - 1):
        x, y = corners[frame]
        assert x - corners[0, 0] == 24 * frame
        crop = panorama.image[y:y + SIZE[1], x:x + SIZE[0]].astype(int)
        jpeg = read_image(out / "frames" / f"{frame:06d}.jpg").astype(int)
        assert np.abs(jpeg - crop).mean() < 3.0  # only JPEG's loss


def test_the_video_holds_every_frame(written: tuple[Path, dict]) -> None:
    out, summary = written
    assert summary["files"]["video"] == str(out / "row.mp4")
    capture = cv2.VideoCapture(str(out / "row.mp4"))
    assert capture.isOpened()
    count = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        assert image.shape == (SIZE[1], SIZE[0], 3)
        count += 1
    capture.release()
    assert count == OPTIONS.frames


def test_same_options_give_the_same_bytes(tmp_path: Path) -> None:
    options = RowVideoOptions(frames=4, size=(128, 96), pan_px=5.5, jitter_px=1.5, blur=1.5,
                              brightness=0.3, seed=2, difficulty="hard")
    for name in ("a", "b"):
        make_row_video(tmp_path / name, options)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.*"))
    assert len(files) == 2 * options.frames + 2
    for path in files:
        assert (tmp_path / "a" / path).read_bytes() == (tmp_path / "b" / path).read_bytes(), path


def test_truth_json_reads_back_exactly(written: tuple[Path, dict]) -> None:
    out, _ = written
    loaded = load_row_truth(out / "truth.json")
    truth = row_truth(draw_panorama(OPTIONS), OPTIONS)
    assert (loaded.fps, loaded.size, loaded.pan_px, loaded.options, loaded.tracks) == (
        truth.fps, truth.size, truth.pan_px, truth.options, truth.tracks)
    assert len(loaded.frames) == len(truth.frames) == OPTIONS.frames
    for a, b in zip(loaded.frames, truth.frames):
        assert (a.frame, a.file, a.camera_x, a.camera_y) == (b.frame, b.file, b.camera_x,
                                                             b.camera_y)
        for x, y in ((a.track_ids, b.track_ids), (a.truncated, b.truncated),
                     (a.visible_fraction, b.visible_fraction), (a.shoots.classes, b.shoots.classes),
                     (a.shoots.boxes, b.shoots.boxes), (a.shoots.keypoints, b.shoots.keypoints),
                     (a.shoots.occlusion, b.shoots.occlusion)):
            assert x.dtype == y.dtype and np.array_equal(x, y)
    document = json.loads((out / "truth.json").read_text())
    shoot = document["frames"][0]["shoots"][0]
    assert set(shoot) == {"track_id", "class_id", "grade", "box", "keypoints", "truncated",
                          "visible_fraction", "occlusion"}
    assert len(shoot["keypoints"]) == schema.NUM_KEYPOINTS


def test_shoots_are_as_large_and_as_dense_as_in_single_scenes() -> None:
    def sides(shoots) -> list[float]:
        return [math.sqrt((s.box[2] - s.box[0]) * (s.box[3] - s.box[1])) for s in shoots]

    row_sides, scene_sides, frame_areas = [], [], 0.0
    for seed in range(6):
        options = RowVideoOptions(frames=9, size=SIZE, pan_px=72.0, seed=seed)
        row_sides += sides(draw_panorama(options).shoots)
        width, height = panorama_size(options)
        frame_areas += width * height / (SIZE[0] * SIZE[1])
        for index in range(4):
            scene_sides += sides(generate_scene(index, seed, SIZE).shoots)
    assert len(row_sides) >= 50 and len(scene_sides) >= 50
    # a scene as wide as the panorama would have a 3.25x longer focal length and shoots
    assert np.median(row_sides) == pytest.approx(np.median(scene_sides), rel=0.15)
    assert len(row_sides) / frame_areas == pytest.approx(len(scene_sides) / 24, rel=0.35)


def test_shake_moves_the_camera_over_the_same_scene(shaken: tuple) -> None:
    panorama, _ = shaken
    assert np.array_equal(panorama.image, draw_panorama(OPTIONS).image)
    steady, moved = camera_path(OPTIONS), camera_path(SHAKEN)
    assert (np.abs(moved - steady) <= 3 * SHAKEN.jitter_px + 0.5).all()
    assert (moved != steady).any(axis=1).sum() >= SHAKEN.frames // 2


def test_blur_and_brightness_change_pixels_not_truth() -> None:
    options = RowVideoOptions(frames=6, size=(128, 96), pan_px=10.0, blur=2.0, brightness=0.4)
    plain = RowVideoOptions(frames=6, size=(128, 96), pan_px=10.0)
    panorama = draw_panorama(options)
    assert np.array_equal(panorama.image, draw_panorama(plain).image)
    truth = row_truth(panorama, options)
    plain_truth = row_truth(panorama, plain)
    assert truth.tracks == plain_truth.tracks
    corners = camera_path(options)
    assert np.array_equal(corners, camera_path(plain))
    changed = 0
    for frame, corner in enumerate(corners):
        image, _ = render_frame(panorama, options, frame, corner)
        crop, _ = render_frame(panorama, plain, frame, corner)
        changed += not np.array_equal(image, crop)
        assert 0.6 <= brightness_gain(options, frame) <= 1.4
    assert changed == options.frames


def test_a_negative_pan_moves_the_camera_right_to_left() -> None:
    options = RowVideoOptions(frames=5, size=(128, 96), pan_px=-7.0)
    corners = camera_path(options)
    margin = 5  # 5% of the shorter side
    assert (corners[:, 0] - margin).tolist() == [28, 21, 14, 7, 0]
    assert (corners[:, 1] == margin).all()
    assert panorama_size(options) == (128 + 28 + 2 * margin, 96 + 2 * margin)


def test_writing_again_replaces_the_frames(tmp_path: Path) -> None:
    make_row_video(tmp_path, RowVideoOptions(frames=5, size=(128, 96)), video=True)
    make_row_video(tmp_path, RowVideoOptions(frames=2, size=(128, 96)))
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        "000000.jpg", "000000_depth.png", "000001.jpg", "000001_depth.png"]
    assert not (tmp_path / "row.mp4").exists()


@pytest.mark.parametrize("changes, option", [
    ({"frames": 0}, "frames"),
    ({"frames": 2.5}, "frames"),
    ({"size": (640,)}, "size"),
    ({"size": 640}, "size"),
    ({"size": (1000, 64)}, "size"),
    ({"pan_px": math.nan}, "pan_px"),
    ({"pan_px": 200.0, "frames": 60}, "pan_px"),
    ({"jitter_px": -1.0}, "jitter_px"),
    ({"jitter_px": 20.0}, "jitter_px"),
    ({"blur": 50.0}, "blur"),
    ({"brightness": 1.5}, "brightness"),
    ({"fps": 0.0}, "fps"),
    ({"seed": -1}, "seed"),
    ({"difficulty": "extreme"}, "difficulty"),
    ({"min_visible": 1.2}, "min_visible"),
])
def test_bad_options_are_refused_by_name(changes: dict, option: str) -> None:
    with pytest.raises(ValueError, match=option):
        RowVideoOptions(**changes)


def test_a_file_that_is_not_a_row_truth_is_refused(tmp_path: Path) -> None:
    (tmp_path / "truth.json").write_text(json.dumps({"frames": []}))
    with pytest.raises(ValueError, match="truth.json"):
        load_row_truth(tmp_path)
