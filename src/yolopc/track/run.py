"""Predicting and tracking in one pass: frames in, results with track ids out, a summary kept.

    >>> run = TrackRun(Predictor(load_backend("best.pt")), TrackerOptions())
    >>> for result in run.stream(["row.mp4"]):
    ...     print(result.frame, result.track_ids)
    >>> run.document()["counts"]           # {"Bud1": 31, "Bud2": 12}

A **sequence** is what one tracker follows: each video file, and each folder's images taken in
name order (a camera that saves frames as files); a new sequence starts a new tracker. Image
frames get their index within their sequence as ``Results.frame``. A frame that cannot be
decoded is reported through ``on_error`` and skipped: the tracker's motion model steps over it,
so a track survives the gap.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from yolopc.inference.predictor import Predictor
from yolopc.inference.results import Results
from yolopc.inference.sources import Frame, Source, is_video
from yolopc.track.summary import MIN_TRACK_FRAMES, TrackBook
from yolopc.track.tracker import ShootTracker, TrackerOptions


def video_fps(path: Path) -> float | None:
    """The frame rate a video file's header declares, or None."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    capture.release()
    return float(fps) if fps and 0 < fps < 1000 else None


class TrackRun:
    """A predictor and one tracker per sequence; ``books`` holds each sequence's tracks.

    options.frame_rate None: each video's own (its header), 30 for folders of frames.
    ``track_seconds`` is the time spent tracking and summarising, network excluded.
    """

    def __init__(self, predictor: Predictor, options: TrackerOptions | None = None,
                 min_frames: int = MIN_TRACK_FRAMES) -> None:
        self.predictor = predictor
        self.options = options or TrackerOptions()
        self.min_frames = min_frames
        self.books: list[TrackBook] = []
        self.results: list[Results] = []
        self.errors: list[str] = []
        self.track_seconds = 0.0
        self._key: str | None = None
        self._tracker: ShootTracker | None = None
        self._position = 0

    def _sequence(self, path: Path | None, name: str, video: bool) -> str:
        """The sequence a frame belongs to; a new one gets a fresh tracker and book."""
        key = name if video else str(path.parent if path is not None else "arrays")
        if key != self._key:
            rate = self.options.frame_rate
            if rate is None:
                rate = (video_fps(path) if video and path is not None else None) or 30.0
            self._tracker = ShootTracker(replace(self.options, frame_rate=rate))
            self.books.append(TrackBook(key, self.options.kpt_conf))
            self._key, self._position = key, 0
        return key

    def stream(self, sources: Iterable[Source], depth: str | Path | None = None,
               camera: Mapping[str, float] | None = None,
               on_error: Callable[[Frame], Any] | None = None) -> Iterator[Results]:
        """Results frame by frame, each with ``track_ids`` and (for image frames) its index in
        its sequence as ``frame``; frames that cannot be read go to ``on_error`` (default: raise
        ``ValueError``) and are skipped by the tracker."""

        def failed(frame: Frame) -> None:
            started = time.perf_counter()
            mid_sequence = frame.frame is not None or (
                frame.path is not None and not is_video(frame.path))
            if mid_sequence:
                self._sequence(frame.path, frame.name, frame.frame is not None)
                index = frame.frame if frame.frame is not None else self._position
                self._tracker.skip()
                self.books[-1].skip(index)
                self._position = index + 1
            self.track_seconds += time.perf_counter() - started
            if on_error is None:
                raise ValueError(frame.error)
            on_error(frame)

        for result in self.predictor.stream(sources, depth=depth, camera=camera,
                                            on_error=failed):
            started = time.perf_counter()
            video = result.frame is not None
            path = Path(result.image)
            self._sequence(path if path.exists() else None, result.image, video)
            index = result.frame if video else self._position
            shoots, ids = self._tracker.update(result.shoots)
            result = replace(result, shoots=shoots, track_ids=ids, frame=index)
            self.books[-1].add(index, result, ids)
            self._position = index + 1
            self.track_seconds += time.perf_counter() - started
            yield result

    def run(self, sources: Iterable[Source], depth: str | Path | None = None,
            camera: Mapping[str, float] | None = None,
            on_error: Callable[[Frame], Any] | None = None) -> TrackRun:
        """Consume :meth:`stream`, keeping every frame's results in ``results``; returns self.
        A frame that cannot be read is skipped and its message kept in ``errors`` (unless
        ``on_error`` is given). (Long videos: iterate :meth:`stream` instead, which keeps
        nothing but the summary.)"""
        def keep(frame: Frame) -> None:
            self.errors.append(frame.error)

        self.results.extend(self.stream(sources, depth, camera, on_error or keep))
        return self

    @property
    def sequence(self) -> str | None:
        """The name of the sequence the last frame belonged to (for writing it as one)."""
        return self._key

    def document(self) -> dict[str, Any]:
        """The ``tracks.json`` record: the tracker's settings, each sequence's summary
        (:meth:`TrackBook.summary`) and the counts per grade over all of them."""
        sequences = [book.summary(self.min_frames) for book in self.books]
        counts: dict[str, int] = {}
        for summary in sequences:
            for grade, count in summary["counts"].items():
                counts[grade] = counts.get(grade, 0) + count
        return {"tracker": self.options.to_dict(),
                "min_frames": self.min_frames, "counts": counts,
                "shoots": sum(counts.values()), "sequences": sequences}
