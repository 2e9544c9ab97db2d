"""What a robot needs from a tracked video: one entry per shoot, at its best view.

:class:`TrackBook` collects the frames of every track and :meth:`TrackBook.summary` turns them
into the ``tracks.json`` record of a sequence:

- **grade** by vote over the track's frames (one vote per frame), with the vote share;
- first and last frame, and the number of frames it was seen in;
- the frame of its **best view**, by a stated rule (:data:`BEST_VIEW_RULE`): a view of the
  voted grade before one of the other grade, a view whose box does not touch the image border
  before a truncated one, then the most keypoints of its grade at or above the keypoint
  confidence, then the highest shoot confidence;
- at that view its picking point, pose angles and, with depth, its 3D picking point (the shoot
  record of that frame, as ``yolopc predict`` writes it);
- counts per grade over the tracks seen in at least ``min_frames`` frames (shorter tracks are
  listed, marked ``counted: false``: most are a false detection or a shoot glimpsed at the edge).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.inference.results import Results
from yolopc.track.tracker import NO_TRACK

EDGE_MARGIN_PX = 2.0
"""A box closer than this to the image border is truncated: part of the shoot is outside."""

MIN_TRACK_FRAMES = 3
"""Tracks seen in fewer frames are listed but not counted."""

BEST_VIEW_RULE = ("the voted grade first; then a box not touching the image border (by "
                  f"{EDGE_MARGIN_PX:g} px); then the most keypoints of the grade at or above the "
                  "keypoint confidence; then the highest shoot confidence")


@dataclass
class _View:
    """A track's best view of one grade so far: its rank, frame and shoot record."""

    rank: tuple[bool, int, float]  # (not truncated, visible keypoints, confidence)
    frame: int
    truncated: bool
    record: dict[str, Any]


@dataclass
class _Track:
    """What a track keeps: its frames, one vote per frame, and its best view of each grade
    (the shoot record, with its pose and 3D, is made only for a view that ranks higher)."""

    first_frame: int
    last_frame: int
    frames_seen: int
    votes: np.ndarray  # (NUM_CLASSES,) frames per grade
    best: dict[int, _View]


def is_truncated(box: np.ndarray, width: int, height: int,
                 margin: float = EDGE_MARGIN_PX) -> bool:
    """Whether a box (4,) xyxy pixels touches the border of a width x height image."""
    x1, y1, x2, y2 = box
    return bool(x1 <= margin or y1 <= margin or x2 >= width - margin or y2 >= height - margin)


class TrackBook:
    """The views of every track of one sequence (video, or folder of frames)."""

    def __init__(self, source: str, kpt_conf: float = 0.5) -> None:
        self.source = source
        self.kpt_conf = kpt_conf
        self.frames = 0
        self.skipped: list[int] = []
        self._tracks: dict[int, _Track] = {}

    def add(self, frame: int, result: Results, track_ids: np.ndarray) -> None:
        """The shoots of one frame (``result``, original pixels) with their (M,) track ids."""
        self.frames = max(self.frames, frame + 1)
        for row, track_id in enumerate(track_ids):
            if track_id == NO_TRACK:
                continue
            class_id = int(result.classes[row])
            owned = np.asarray(schema.CLASS_KEYPOINT_MASK[class_id], bool)
            visible = int((result.keypoints[row, owned, 2] >= self.kpt_conf).sum())
            truncated = is_truncated(result.boxes[row], result.width, result.height)
            track = self._tracks.get(int(track_id))
            if track is None:
                track = self._tracks[int(track_id)] = _Track(
                    frame, frame, 0, np.zeros(schema.NUM_CLASSES, np.int64), {})
            track.last_frame, track.frames_seen = frame, track.frames_seen + 1
            track.votes[class_id] += 1
            rank = (not truncated, visible, float(result.scores[row]))
            if class_id not in track.best or rank > track.best[class_id].rank:
                one = replace(result, shoots=result.shoots.select([row]), track_ids=None)
                track.best[class_id] = _View(rank, frame, truncated, one.shoot_records()[0])

    def skip(self, frame: int) -> None:
        """A frame that could not be read."""
        self.frames = max(self.frames, frame + 1)
        self.skipped.append(frame)

    def summary(self, min_frames: int = MIN_TRACK_FRAMES) -> dict[str, Any]:
        """The ``tracks.json`` record of this sequence (see the module docstring)."""
        tracks = [self._summary(track_id, track, min_frames)
                  for track_id, track in sorted(self._tracks.items())]
        counts = {name: sum(1 for t in tracks if t["counted"] and t["grade"] == name)
                  for name in schema.CLASS_NAMES}
        return {"source": self.source, "frames": self.frames, "skipped_frames": self.skipped,
                "min_frames": min_frames, "best_view_rule": BEST_VIEW_RULE,
                "counts": counts, "shoots": sum(counts.values()), "tracks": tracks}

    def _summary(self, track_id: int, track: _Track, min_frames: int) -> dict[str, Any]:
        class_id = int(np.argmax(track.votes))  # a tie goes to Bud1, the grade of fewer keypoints
        best = track.best[class_id]  # the voted grade's best view (BEST_VIEW_RULE)
        record = best.record
        return {"track_id": track_id, "grade": schema.CLASS_NAMES[class_id],
                "class_id": class_id,
                "vote_share": round(float(track.votes[class_id] / track.frames_seen), 4),
                "frames_seen": track.frames_seen, "first_frame": track.first_frame,
                "last_frame": track.last_frame, "counted": track.frames_seen >= min_frames,
                "best_frame": best.frame, "best_view": {
                    "grade": record["grade"], "confidence": record["confidence"],
                    "truncated": best.truncated, "box": record["box"],
                    "picking_point": record["picking_point"],
                    "overall_angle_deg": record["pose"].get("overall_angle_deg"),
                    "pose": record["pose"],
                    "picking_point_3d_mm": record["picking_point_3d_mm"],
                    "pose_3d": record["pose_3d"]}}
