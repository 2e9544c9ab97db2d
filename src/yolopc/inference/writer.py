"""Writing predictions to disk: JSON records, annotated images, Labelme files for correction.

- ``save_json``: ``OUT/NAME.json`` per image; one ``OUT/NAME.jsonl`` per video, a record per frame.
- ``save_img``: ``OUT/NAME.jpg`` (the source's suffix kept for images); video frames go to
  ``OUT/NAME/000123.jpg``.
- ``save_video``: the annotated frames of each video (or tracked sequence) as ``OUT/NAME.mp4``
  at ``fps``.
- ``sequence``: a folder of frames that ``yolopc track`` follows as one video is written as one:
  its records to ``OUT/SEQUENCE.jsonl``, its drawn frames to ``OUT/SEQUENCE/000123.jpg``.
- ``save_labelme``: ``NAME.json`` next to each source image, in Labelme 5 format, so that the
  predictions can be corrected in Labelme and read back by ``yolopc convert``. An existing
  file there is never overwritten: it is reported in :attr:`PredictionWriter.skipped`.

Two sources with the same file name get ``NAME_2``, ``NAME_3``... in ``OUT``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

import cv2
import numpy as np

from yolopc.data.formats import IMAGE_SUFFIXES
from yolopc.data.imageio import write_image
from yolopc.inference.results import Results


class PredictionWriter:
    """Writes each :class:`Results` it is given; :meth:`close` finishes open ``.jsonl`` files."""

    def __init__(self, out: Path, save_json: bool = False, save_img: bool = False,
                 save_labelme: bool = False, save_video: bool = False,
                 fps: float = 30.0) -> None:
        self.out = Path(out)
        self.save_json, self.save_img, self.save_labelme = save_json, save_img, save_labelme
        self.save_video, self.fps = save_video, fps
        self._videos: dict[str, cv2.VideoWriter] = {}
        self.written: list[Path] = []
        self.skipped: list[tuple[str, str]] = []
        self._stems: dict[str, str] = {}
        self._jsonl: dict[str, IO[str]] = {}
        if save_json or save_img or save_video:
            self.out.mkdir(parents=True, exist_ok=True)

    def _stem(self, name: str) -> str:
        """A unique output stem per source name."""
        if name not in self._stems:
            stem, n = Path(name).stem, 2
            taken = set(self._stems.values())
            candidate = stem
            while candidate in taken:
                candidate, n = f"{stem}_{n}", n + 1
            self._stems[name] = candidate
        return self._stems[name]

    def write(self, result: Results, sequence: str | None = None) -> None:
        """Write one image's (or frame's) results; ``sequence``: the name of the tracked
        sequence it is frame ``result.frame`` of (default: its video, if any)."""
        stem = self._stem(sequence or result.image)
        in_video = result.frame is not None
        if self.save_json:
            if not in_video:
                path = self.out / f"{stem}.json"
                path.write_text(result.to_json(indent=1))
                self.written.append(path)
            else:
                if stem not in self._jsonl:
                    path = self.out / f"{stem}.jsonl"
                    self._jsonl[stem] = path.open("w")
                    self.written.append(path)
                self._jsonl[stem].write(result.to_json() + "\n")
        if (self.save_img or self.save_video) and result.original is not None:
            drawn = result.plot()
            if self.save_img:
                if not in_video:
                    suffix = Path(result.image).suffix.lower()
                    path = self.out / (stem + (suffix if suffix in IMAGE_SUFFIXES else ".jpg"))
                else:
                    path = self.out / stem / f"{result.frame:06d}.jpg"
                write_image(path, drawn)
                self.written.append(path)
            if self.save_video and in_video:
                self._video(stem, drawn).write(drawn)
        if self.save_labelme:
            self._write_labelme(result)

    def _video(self, stem: str, frame: np.ndarray) -> cv2.VideoWriter:
        """The open ``OUT/STEM.mp4`` of a sequence, made at the size of its first frame."""
        if stem not in self._videos:
            path = self.out / f"{stem}.mp4"
            height, width = frame.shape[:2]
            video = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                                    (width, height))
            if not video.isOpened():
                raise ValueError(f"{path}: OpenCV cannot write an mp4 video here")
            self._videos[stem] = video
            self.written.append(path)
        return self._videos[stem]

    def _write_labelme(self, result: Results) -> None:
        source = Path(result.image)
        if result.frame is not None or not source.is_file():
            self.skipped.append((result.image, "Labelme files are written for image files only"))
            return
        path = source.with_suffix(".json")
        if path.exists():
            self.skipped.append((str(path), "exists; not overwritten"))
            return
        path.write_text(json.dumps(result.to_labelme(source.name), indent=1))
        self.written.append(path)

    def close(self) -> None:
        for handle in self._jsonl.values():
            handle.close()
        for video in self._videos.values():
            video.release()
        self._jsonl.clear()
        self._videos.clear()

    def __enter__(self) -> PredictionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
