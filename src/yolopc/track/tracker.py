"""Shoot identities across video frames: a kept multi-object tracker, and keypoint smoothing.

The association is the ``trackers`` library's (Roboflow, Apache-2.0): ByteTrack by default,
SORT or OC-SORT on request. Boxes are associated whatever their grade (a shoot has one grade,
which can flicker between frames; :mod:`yolopc.track.summary` settles it by vote). What yolopc
adds is what a box tracker does not carry: each shoot's keypoints, smoothed along its track.

Keypoint smoothing: per track, an exponential moving average of each keypoint's position
relative to its box (offset from the box centre over the box's size), put back on the current
box. The box follows the camera; the layout of the shoot inside it, which a single frame's
network output makes jitter, is averaged: ``smooth`` is the weight of the newest frame
(1: no smoothing). A keypoint the network is not confident of (below ``kpt_conf``) neither
feeds nor takes the average.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from yolopc.detections import Detections

TRACKERS: tuple[str, ...] = ("bytetrack", "sort", "ocsort")
"""The association methods of ``--tracker``, all from the ``trackers`` library."""

NO_TRACK = -1
"""The track id of a detection that belongs to no confirmed track yet."""


@dataclass(frozen=True)
class TrackerOptions:
    """How shoots are followed from frame to frame.

    tracker: one of :data:`TRACKERS`; frame_rate: frames per second of the source (the lost
    buffer is scaled by it; None: 30, or a video's own in :class:`~yolopc.track.run.TrackRun`);
    lost_frames: frames (at 30 fps) a track survives unseen;
    min_frames: consecutive detections before a track gets an id; match_iou: lowest IoU
    between a track's predicted box and a detection to associate them; high_conf: ByteTrack's
    split between first-stage (confident) and second-stage detections; new_track_conf:
    lowest confidence that starts a track; smooth: weight of the
    newest frame in the keypoint average (1: none); kpt_conf: keypoints below it count as
    missing. The detector's own ``conf`` is the floor of what the tracker sees: run it low
    (``yolopc track`` uses 0.1), as ByteTrack's second stage continues tracks with the weak
    detections.
    """

    tracker: str = "bytetrack"
    frame_rate: float | None = None
    lost_frames: int = 30
    min_frames: int = 2
    match_iou: float = 0.2
    high_conf: float = 0.4
    new_track_conf: float = 0.4
    smooth: float = 1.0
    kpt_conf: float = 0.5

    def __post_init__(self) -> None:
        if self.tracker not in TRACKERS:
            raise ValueError(f"unknown tracker {self.tracker!r}; choose one of "
                             f"{', '.join(TRACKERS)}")
        if self.frame_rate is not None and not self.frame_rate > 0:
            raise ValueError(f"frame_rate must be positive, got {self.frame_rate}")
        if self.lost_frames < 0 or self.min_frames < 1:
            raise ValueError("lost_frames must be >= 0 and min_frames >= 1")
        if not 0.0 < self.smooth <= 1.0:
            raise ValueError(f"smooth must be in (0, 1], got {self.smooth}")

    def to_dict(self) -> dict:
        return asdict(self)


def _library_tracker(options: TrackerOptions):
    """The ``trackers`` object for ``options``; a clear error when the extra is missing."""
    try:
        import trackers
    except ImportError as error:
        raise ValueError("tracking needs the track extra: pip install 'yolopc[track]' "
                         f"({error})") from None
    common = {"lost_track_buffer": options.lost_frames, "frame_rate": options.frame_rate or 30.0,
              "minimum_consecutive_frames": options.min_frames,
              "minimum_iou_threshold": options.match_iou}
    if options.tracker == "bytetrack":
        return trackers.ByteTrackTracker(track_activation_threshold=options.new_track_conf,
                                         high_conf_det_threshold=options.high_conf, **common)
    if options.tracker == "sort":
        return trackers.SORTTracker(track_activation_threshold=options.new_track_conf, **common)
    return trackers.OCSORTTracker(high_conf_det_threshold=options.high_conf, **common)


class ShootTracker:
    """Gives every detected shoot of a frame sequence a track id.

    >>> tracker = ShootTracker(TrackerOptions())
    >>> for shoots in frames:                # Detections of one frame, in its pixels
    ...     shoots, ids = tracker.update(shoots)

    Call :meth:`skip` for a frame that could not be read, so that the motion model steps over
    it, and make a new tracker for each video.
    """

    def __init__(self, options: TrackerOptions | None = None) -> None:
        self.options = options or TrackerOptions()
        self._tracker = _library_tracker(self.options)
        self._layouts: dict[int, np.ndarray] = {}  # track id -> (K, 3) relative x, y, weight

    def update(self, shoots: Detections) -> tuple[Detections, np.ndarray]:
        """``(shoots, track_ids)``: the detections the tracker kept (confident ones, and weak
        ones that continue a track), in its order, their keypoints smoothed along their track,
        and (M,) int64 ids (:data:`NO_TRACK` for a detection that starts no confirmed track)."""
        import supervision as sv

        detections = sv.Detections(
            xyxy=shoots.boxes.astype(np.float32).reshape(-1, 4),
            confidence=shoots.scores.astype(np.float32),
            class_id=shoots.classes.astype(int),
            data={"index": np.arange(len(shoots))})
        tracked = self._tracker.update(detections)
        order = np.asarray(tracked.data["index"], dtype=np.int64) if len(tracked) else \
            np.zeros((0,), np.int64)
        ids = np.asarray(tracked.tracker_id, dtype=np.int64).reshape(-1)
        if len(ids):
            ids = np.where(ids >= 0, ids + 1, NO_TRACK)  # 1-based ids, as the synthetic truth
        kept = shoots.select(order)
        # what ByteTrack's second stage could not attach is noise, not a shoot
        useful = (ids != NO_TRACK) | (kept.scores >= self.options.new_track_conf)
        kept, ids = kept.select(useful), ids[useful]
        return self._smoothed(kept, ids), ids

    def skip(self) -> None:
        """A frame without detections to give (it could not be decoded): tracks age by one."""
        self.update(Detections())

    def _smoothed(self, shoots: Detections, ids: np.ndarray) -> Detections:
        """``shoots`` with keypoints averaged along their tracks (see the module docstring)."""
        if self.options.smooth >= 1.0 or not len(shoots):
            return shoots
        keypoints = shoots.keypoints.copy()
        for row, track_id in enumerate(ids):
            if track_id == NO_TRACK:
                continue
            centre, size = _box_frame(shoots.boxes[row])
            relative = (keypoints[row, :, :2] - centre) / size
            usable = keypoints[row, :, 2] >= self.options.kpt_conf
            layout = self._layouts.get(int(track_id))
            if layout is None:
                layout = np.zeros((keypoints.shape[1], 3))
            weight = np.where(usable, np.where(layout[:, 2] > 0, self.options.smooth, 1.0), 0.0)
            layout[:, :2] = (1 - weight[:, None]) * layout[:, :2] + weight[:, None] * relative
            layout[:, 2] = np.maximum(layout[:, 2], usable)
            self._layouts[int(track_id)] = layout
            keypoints[row, usable, :2] = centre + layout[usable, :2] * size
        return Detections(shoots.classes, shoots.scores, shoots.boxes, keypoints)


def _box_frame(box: np.ndarray) -> tuple[np.ndarray, float]:
    """A box's centre (2,) and size (sqrt of its area, at least 1 px)."""
    x1, y1, x2, y2 = box
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2]), max(1.0, float(np.sqrt(
        max(x2 - x1, 0.0) * max(y2 - y1, 0.0))))
