"""TrackRun and ``yolopc track`` on a synthetic row video: a detector that sees the truth gives
one track per shoot, a frame that cannot be decoded is reported and bridged, and the command
writes tracks.json, the per-frame records (with track ids) and a drawn video."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from yolopc import schema
from yolopc.api import YOLOPC
from yolopc.cli import main
from yolopc.data.synth_video import RowVideoOptions, load_row_truth, make_row_video
from yolopc.inference.predictor import Predictor, letterbox_image
from yolopc.inference.results import load_json_schema
from yolopc.track.run import TrackRun
from yolopc.track.tracker import TrackerOptions

IMGSZ = 320
BROKEN = 6  # the frame whose file is damaged


class TruthBackend:
    """Answers frame after frame with that frame's true shoots, as decoded network rows in
    letterboxed pixels (confidence 0.9), skipping the frames in ``skip`` (never decoded)."""

    dynamic = False

    def __init__(self, truth, skip: set[int]) -> None:
        self.frames = [f for f in truth.frames if f.frame not in skip]
        self.imgsz, self.seen = IMGSZ, 0
        width, height = truth.size
        _, self.ratio, self.pad = letterbox_image(np.zeros((height, width, 3), np.uint8), IMGSZ)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        nc, k = schema.NUM_CLASSES, schema.NUM_KEYPOINTS
        rows = np.zeros((len(images), 64, 5 + nc + 3 * k), np.float32)
        scale, pad = np.array(self.ratio), np.array(self.pad)
        for b in range(len(images)):
            shoots = self.frames[self.seen + b].shoots
            for n, (c, box, kpts) in enumerate(zip(shoots.classes, shoots.boxes,
                                                   shoots.keypoints)):
                rows[b, n, :4] = box.reshape(2, 2).dot(np.diag(scale)).reshape(4) + np.tile(pad, 2)
                rows[b, n, 4], rows[b, n, 5 + int(c)] = 0.9, 1.0
                xy = kpts[:, :2] * scale + pad
                rows[b, n, 5 + nc:] = np.concatenate([xy, (kpts[:, 2:] > 0) * 0.9], 1).ravel()
        self.seen += len(images)
        return rows


@pytest.fixture(scope="module")
def row(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("row")
    make_row_video(folder, RowVideoOptions(frames=14, size=(320, 240), pan_px=6.0, seed=4))
    (folder / "frames" / f"{BROKEN:06d}.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    return folder


def test_a_detector_that_sees_the_truth_gives_one_track_per_shoot(row):
    truth = load_row_truth(row / "truth.json")
    errors = []
    backend = TruthBackend(truth, skip={BROKEN})
    run = TrackRun(Predictor(backend, conf=0.1, keep_images=False), TrackerOptions(),
                   min_frames=3).run([row / "frames"], on_error=errors.append)
    assert len(errors) == 1 and f"{BROKEN:06d}.jpg" in errors[0].error
    assert [r.frame for r in run.results] == [i for i in range(14) if i != BROKEN]
    document = run.document()
    (sequence,) = document["sequences"]
    assert sequence["skipped_frames"] == [BROKEN] and sequence["frames"] == 14

    given: dict[int, set[int]] = {}  # true identity -> track ids given to it
    for result in run.results:
        frame = truth.frames[result.frame]
        for box, track_id in zip(result.boxes, result.track_ids):
            if track_id < 1:
                continue
            row_ = int(np.argmin(np.abs(frame.shoots.boxes - box).sum(1)))
            given.setdefault(int(frame.track_ids[row_]), set()).add(int(track_id))
    long_lived = [t for t in truth.tracks if t.frames >= 4]
    assert long_lived and all(len(given.get(t.track_id, ())) == 1 for t in long_lived), given
    assert len({i for ids in given.values() for i in ids}) == len(given)  # none shared

    counted = [t for t in sequence["tracks"] if t["counted"]]
    by_grade = {name: sum(t["grade"] == name for t in counted) for name in schema.CLASS_NAMES}
    assert document["counts"] == by_grade
    assert len(counted) >= len(long_lived)
    for track in counted:  # the best view's picking point is that shoot's true one
        frame = truth.frames[track["best_frame"]]
        box = np.array(track["best_view"]["box"])
        row_ = int(np.argmin(np.abs(frame.shoots.boxes - box).sum(1)))
        picking = frame.shoots.keypoints[row_, schema.KEYPOINT_INDEX["picking_point"]]
        if picking[2] > 0 and track["best_view"]["picking_point"] is not None:
            assert np.allclose(track["best_view"]["picking_point"], picking[:2], atol=0.6)


def test_yolopc_track_writes_tracks_records_and_a_drawn_video(row, tmp_path, capsys):
    weights = YOLOPC.from_preset("yolo-pc-n")
    weights.imgsz = 128
    path = weights.save(tmp_path / "m.pt")
    code = main(["track", str(row / "frames"), "--weights", str(path), "--save-json",
                 "--save-video", "--project", str(tmp_path / "runs"), "--name", "t", "--quiet",
                 "--fps", "10", "--depth", str(row / "frames"), "--camera",
                 str(row / "camera.json")])
    out = capsys.readouterr()
    assert code == 1 and f"{BROKEN:06d}.jpg" in out.err  # the damaged frame, named
    folder = tmp_path / "runs" / "t"
    document = json.loads((folder / "tracks.json").read_text())
    assert document["sequences"][0]["skipped_frames"] == [BROKEN]
    assert document["tracker"]["tracker"] == "bytetrack"
    (records,) = list(folder.glob("*.jsonl"))
    lines = [json.loads(line) for line in records.read_text().splitlines()]
    assert [r["frame"] for r in lines] == [i for i in range(14) if i != BROKEN]
    validator = jsonschema.Draft202012Validator(load_json_schema())
    for record in lines:
        validator.validate(record)
        assert all("track_id" in shoot for shoot in record["shoots"])
    (video,) = list(folder.glob("*.mp4"))
    capture = cv2.VideoCapture(str(video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 13
    capture.release()


def test_predict_track_is_an_alias(row, tmp_path, capsys):
    weights = YOLOPC.from_preset("yolo-pc-n")
    weights.imgsz = 128
    path = weights.save(tmp_path / "m.pt")
    code = main(["predict", str(row / "frames"), "--weights", str(path), "--track",
                 "--project", str(tmp_path / "runs"), "--name", "p", "--quiet"])
    capsys.readouterr()
    assert code == 1 and (tmp_path / "runs" / "p" / "tracks.json").is_file()


def test_the_python_api_tracks_a_folder_of_frames(row):
    model = YOLOPC.from_preset("yolo-pc-n")
    model.imgsz = 128
    run = model.track(row / "frames", min_frames=2, smooth=0.5)
    assert [r.frame for r in run.results] == [i for i in range(14) if i != BROKEN]
    assert len(run.errors) == 1 and f"{BROKEN:06d}.jpg" in run.errors[0]
    assert run.options.smooth == 0.5 and run.min_frames == 2
    document = run.document()
    assert document["tracker"]["tracker"] == "bytetrack" and len(document["sequences"]) == 1
    assert all(r.track_ids is not None and len(r.track_ids) == len(r) for r in run.results)
