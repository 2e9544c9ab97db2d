"""Reading video files: a frame that fails to decode mid-video is reported, and reading goes on."""

from __future__ import annotations

import cv2
import numpy as np

from yolopc.inference.sources import iter_frames


def write_video(path, frames: int = 20) -> None:
    """An MJPG video whose frame i shows a bright bar at column 4 * i."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for i in range(frames):
        image = np.full((64, 96, 3), 30, np.uint8)
        image[:, 4 * i:4 * i + 3] = 250
        writer.write(image)
    writer.release()


def damage_frame(path, frame: int) -> None:
    """Zero the JPEG data of one frame (from its start-of-image marker to the next one's)."""
    data = bytearray(path.read_bytes())
    starts = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    start, end = starts[frame], starts[frame + 1]
    data[start:end - 8] = bytes(end - 8 - start)
    path.write_bytes(bytes(data))


def test_a_frame_that_fails_to_decode_is_reported_and_skipped(tmp_path):
    video = tmp_path / "row.avi"
    write_video(video, 20)
    damage_frame(video, 7)
    frames = list(iter_frames([video]))
    errors = [f for f in frames if f.error]
    good = [f for f in frames if not f.error]
    assert [f.frame for f in errors] == [7] and "frame 7" in errors[0].error
    assert "row.avi" in errors[0].error
    assert [f.frame for f in frames] == list(range(20))  # in order, nothing lost silently
    for f in good:  # each frame is the one its index says: the bar sits at column 4 * i
        assert abs(int(f.image[32, :, 1].argmax()) - 4 * f.frame) <= 2


def test_an_intact_video_gives_every_frame_and_no_error(tmp_path):
    video = tmp_path / "row.avi"
    write_video(video, 12)
    frames = list(iter_frames([video]))
    assert [f.frame for f in frames] == list(range(12)) and not any(f.error for f in frames)
