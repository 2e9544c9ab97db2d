"""ShootTracker and TrackBook on detections of known identity: shoots sliding past a panning
camera, with the network's jitter, missed frames and a flickering grade."""

from __future__ import annotations

import numpy as np
import pytest

from yolopc import schema
from yolopc.detections import Detections
from yolopc.inference.results import Results
from yolopc.track.summary import TrackBook, is_truncated
from yolopc.track.tracker import NO_TRACK, ShootTracker, TrackerOptions

WIDTH, HEIGHT = 640, 480
PAN = 8.0  # px per frame


def true_shoots(frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ids (N,), classes, boxes (N, 4) and keypoints (N, 6, 3) of five shoots in a row,
    moving left by PAN px a frame; keypoints at fixed places inside each box."""
    ids, classes, boxes = [], [], []
    for k in range(5):
        x = 60 + 130 * k - PAN * frame
        y = 120 + 40 * (k % 3)
        ids.append(k + 1)
        classes.append(k % 2)
        boxes.append([x, y, x + 50, y + 70])
    boxes = np.array(boxes, float)
    layout = np.array([[0.5, 0.05], [0.2, 0.3], [0.8, 0.35], [0.4, 0.6], [0.6, 0.65],
                       [0.5, 0.95]])
    keypoints = np.zeros((5, 6, 3))
    keypoints[:, :, :2] = boxes[:, None, :2] + layout[None] * (boxes[:, 2:] - boxes[:, :2])[:, None]
    keypoints[:, :, 2] = 0.9
    for row, c in enumerate(classes):
        keypoints[row, ~np.asarray(schema.CLASS_KEYPOINT_MASK[c], bool)] = 0
    inside = (boxes[:, 2] > 0) & (boxes[:, 0] < WIDTH)
    boxes = boxes.copy()
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, WIDTH)
    return np.array(ids)[inside], np.array(classes)[inside], boxes[inside], keypoints[inside]


def noisy(frame: int, rng: np.random.Generator, kpt_noise: float = 2.0) -> tuple[np.ndarray,
                                                                                 Detections]:
    ids, classes, boxes, keypoints = true_shoots(frame)
    boxes = boxes + rng.normal(0, 1.0, boxes.shape)
    keypoints = keypoints.copy()
    keypoints[:, :, :2] += rng.normal(0, kpt_noise, keypoints[:, :, :2].shape)
    scores = rng.uniform(0.6, 0.95, len(ids))
    return ids, Detections(classes.astype(np.int64), scores, boxes, keypoints)


def identity_map(frames: int, options: TrackerOptions, drop=(), rng_seed: int = 0):
    """Run the tracker; true id -> set of track ids given to it."""
    rng = np.random.default_rng(rng_seed)
    tracker = ShootTracker(options)
    given: dict[int, set[int]] = {}
    for frame in range(frames):
        true_ids, shoots = noisy(frame, rng)
        if frame in drop:
            tracker.skip()
            continue
        kept, ids = tracker.update(shoots)
        for box, track_id in zip(kept.boxes, ids):
            if track_id == NO_TRACK:
                continue
            centre = (box[:2] + box[2:]) / 2
            _, _, true_boxes, _ = true_shoots(frame)
            row = int(np.argmin(np.abs((true_boxes[:, :2] + true_boxes[:, 2:]) / 2
                                       - centre).sum(1)))
            given.setdefault(int(true_ids[row]), set()).add(int(track_id))
    return given


@pytest.mark.parametrize("tracker", ["bytetrack", "sort", "ocsort"])
def test_every_shoot_keeps_one_id_while_the_camera_pans(tracker):
    given = identity_map(30, TrackerOptions(tracker=tracker))
    assert set(given) == {1, 2, 3, 4, 5}
    assert all(len(ids) == 1 for ids in given.values()), given
    assert len(set().union(*given.values())) == 5  # and no two shoots share one


def test_a_skipped_frame_does_not_break_the_tracks():
    given = identity_map(30, TrackerOptions(), drop={10, 11})
    assert all(len(ids) == 1 for ids in given.values()), given


def test_smoothing_brings_keypoints_closer_to_the_truth():
    def error(smooth: float) -> float:
        rng = np.random.default_rng(3)
        tracker = ShootTracker(TrackerOptions(smooth=smooth))
        errors = []
        for frame in range(40):
            _, shoots = noisy(frame, rng, kpt_noise=3.0)
            kept, ids = tracker.update(shoots)
            _, classes, boxes, truth = true_shoots(frame)
            for row in np.flatnonzero(ids != NO_TRACK):
                match = int(np.argmin(np.abs(boxes - kept.boxes[row]).sum(1)))
                owned = np.asarray(schema.CLASS_KEYPOINT_MASK[classes[match]], bool)
                errors.append(np.linalg.norm(kept.keypoints[row, owned, :2]
                                             - truth[match, owned, :2], axis=1).mean())
        return float(np.mean(errors))

    raw, smoothed = error(1.0), error(0.3)
    assert smoothed < 0.8 * raw, (raw, smoothed)


def test_options_are_checked():
    with pytest.raises(ValueError, match="unknown tracker"):
        TrackerOptions(tracker="deepsort")
    with pytest.raises(ValueError, match="smooth"):
        TrackerOptions(smooth=0.0)


def frame_result(frame: int, classes, scores, boxes) -> Results:
    keypoints = np.zeros((len(classes), 6, 3))
    for row, (c, box) in enumerate(zip(classes, boxes)):
        owned = np.asarray(schema.CLASS_KEYPOINT_MASK[c], bool)
        keypoints[row, owned, :2] = (np.asarray(box[:2]) + np.asarray(box[2:])) / 2
        keypoints[row, owned, 2] = 0.9
    return Results("row.mp4", WIDTH, HEIGHT,
                   Detections(np.array(classes), np.array(scores, float),
                              np.array(boxes, float), keypoints), frame=frame)


def test_the_summary_votes_the_grade_and_picks_the_best_view():
    book = TrackBook("row.mp4")
    views = [  # frame, grade, confidence, box: truncated at the left edge first
        (0, 1, 0.95, [0, 100, 40, 160]),
        (1, 1, 0.70, [20, 100, 70, 160]),
        (2, 0, 0.90, [40, 100, 90, 160]),
        (3, 1, 0.80, [60, 100, 110, 160]),
    ]
    for frame, grade, score, box in views:
        book.add(frame, frame_result(frame, [grade], [score], [box]), np.array([7]))
    book.add(4, frame_result(4, [0, 0], [0.9, 0.9], [[300, 300, 340, 350], [400, 10, 430, 50]]),
             np.array([8, NO_TRACK]))
    summary = book.summary(min_frames=3)
    first, second = summary["tracks"]
    assert first["track_id"] == 7 and first["grade"] == "Bud2" and first["vote_share"] == 0.75
    assert (first["first_frame"], first["last_frame"], first["frames_seen"]) == (0, 3, 4)
    # frame 0 is the most confident Bud2 view but truncated; frame 2 is a Bud1 view
    assert first["best_frame"] == 3 and first["best_view"]["truncated"] is False
    assert first["best_view"]["picking_point"] == [85.0, 130.0]
    assert second["counted"] is False  # one frame: listed, not counted
    assert summary["counts"] == {"Bud1": 0, "Bud2": 1} and summary["shoots"] == 1


def test_truncation_is_a_box_at_the_border():
    assert is_truncated(np.array([0.5, 10, 50, 60]), WIDTH, HEIGHT)
    assert is_truncated(np.array([100, 10, 639, 60]), WIDTH, HEIGHT)
    assert not is_truncated(np.array([100, 10, 200, 60]), WIDTH, HEIGHT)
