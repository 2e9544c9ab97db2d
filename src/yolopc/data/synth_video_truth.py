"""The truth of a synthetic row video (``synth_video``) and its ``truth.json`` form.

Per frame, arrays of its shoots in frame pixels (:class:`FrameTruth`, the shoots as
``formats.Shoots``); per shoot of the panorama seen at all, its track (:class:`TrackTruth`).
Floats are written with full precision, so a truth read back equals the one written.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots


@dataclass(frozen=True)
class FrameTruth:
    """The shoots of one frame, N of them, in frame pixels.

    camera_x, camera_y: the panorama pixel at the frame's top-left corner (a panorama point
    (X, Y) is at (X - camera_x, Y - camera_y)); track_ids: (N,) int64, 1-based; shoots: classes,
    boxes (N, 4) xyxy clipped to the frame, keypoints (N, 6, 3) ``(x, y, v)`` in schema order
    (v 2 visible, 1 occluded, 0 with x = y = 0: not owned or outside the frame), occlusion (N,)
    share of the shoot's pixels inside the frame that something in front hides; truncated: (N,)
    bool, the box reaches the frame's edge; visible_fraction: (N,) share of the box inside.
    """

    frame: int
    file: str
    camera_x: float
    camera_y: float
    track_ids: np.ndarray
    shoots: Shoots
    truncated: np.ndarray
    visible_fraction: np.ndarray


@dataclass(frozen=True)
class TrackTruth:
    """One shoot of the panorama seen in at least one frame; panorama_box: (4,) xyxy px of the
    whole shoot in panorama pixels; frames: how many frames hold it."""

    track_id: int
    grade: str
    class_id: int
    first_frame: int
    last_frame: int
    frames: int
    panorama_box: tuple[float, float, float, float]


@dataclass(frozen=True)
class RowTruth:
    """The truth of a row video: size (width, height) px of a frame; options as written."""

    fps: float
    size: tuple[int, int]
    pan_px: float
    options: dict
    frames: list[FrameTruth]
    tracks: list[TrackTruth]


def truth_document(truth: RowTruth) -> dict:
    """``truth.json``: ``{"fps", "size", "pan_px", "options", "frames": [{"frame", "file",
    "camera_x", "camera_y", "shoots": [{"track_id", "class_id", "grade", "box", "keypoints",
    "truncated", "visible_fraction", "occlusion"}]}], "tracks": [{"track_id", "grade",
    "class_id", "first_frame", "last_frame", "frames", "panorama_box"}]}``, units as in
    :class:`FrameTruth` and :class:`TrackTruth`."""
    frames = []
    for frame in truth.frames:
        shoots = []
        for n, track_id in enumerate(frame.track_ids):
            class_id = int(frame.shoots.classes[n])
            shoots.append({
                "track_id": int(track_id), "class_id": class_id,
                "grade": schema.CLASS_NAMES[class_id],
                "box": [float(v) for v in frame.shoots.boxes[n]],
                "keypoints": [[float(x), float(y), int(v)]
                              for x, y, v in frame.shoots.keypoints[n]],
                "truncated": bool(frame.truncated[n]),
                "visible_fraction": float(frame.visible_fraction[n]),
                "occlusion": float(frame.shoots.occlusion[n]),
            })
        frames.append({"frame": frame.frame, "file": frame.file, "camera_x": frame.camera_x,
                       "camera_y": frame.camera_y, "shoots": shoots})
    return {"fps": truth.fps, "size": list(truth.size), "pan_px": truth.pan_px,
            "options": truth.options, "frames": frames,
            "tracks": [{**asdict(track), "panorama_box": list(track.panorama_box)}
                       for track in truth.tracks]}


def truth_from_document(document: dict) -> RowTruth:
    """The inverse of :func:`truth_document`; ``KeyError``, ``TypeError`` or ``ValueError``
    when the document is not one."""
    return RowTruth(
        fps=float(document["fps"]), size=tuple(document["size"]),
        pan_px=float(document["pan_px"]), options=document["options"],
        frames=[_frame_from_json(entry) for entry in document["frames"]],
        tracks=[TrackTruth(**{**entry, "panorama_box": tuple(entry["panorama_box"])})
                for entry in document["tracks"]])


def _frame_from_json(entry: dict) -> FrameTruth:
    shoots = entry["shoots"]
    return FrameTruth(
        frame=int(entry["frame"]), file=entry["file"], camera_x=float(entry["camera_x"]),
        camera_y=float(entry["camera_y"]),
        track_ids=np.array([s["track_id"] for s in shoots], np.int64),
        shoots=Shoots.stack([s["class_id"] for s in shoots], [s["box"] for s in shoots],
                            [np.asarray(s["keypoints"], np.float64) for s in shoots],
                            [s["occlusion"] for s in shoots]),
        truncated=np.array([s["truncated"] for s in shoots], bool),
        visible_fraction=np.array([s["visible_fraction"] for s in shoots], np.float64),
    )
