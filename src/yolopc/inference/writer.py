"""Writing predictions to disk: JSON records, annotated images, Labelme files for correction.

- ``save_json``: ``OUT/NAME.json`` per image; one ``OUT/NAME.jsonl`` per video, a record per frame.
- ``save_img``: ``OUT/NAME.jpg`` (the source's suffix kept for images); video frames go to
  ``OUT/NAME/000123.jpg``.
- ``save_labelme``: ``NAME.json`` next to each source image, in Labelme 5 format, so that the
  predictions can be corrected in Labelme and read back by ``yolopc convert``. An existing
  file there is never overwritten: it is reported in :attr:`PredictionWriter.skipped`.

Two sources with the same file name get ``NAME_2``, ``NAME_3``... in ``OUT``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

from yolopc.data.formats import IMAGE_SUFFIXES
from yolopc.data.imageio import write_image
from yolopc.inference.results import Results


class PredictionWriter:
    """Writes each :class:`Results` it is given; :meth:`close` finishes open ``.jsonl`` files."""

    def __init__(self, out: Path, save_json: bool = False, save_img: bool = False,
                 save_labelme: bool = False) -> None:
        self.out = Path(out)
        self.save_json, self.save_img, self.save_labelme = save_json, save_img, save_labelme
        self.written: list[Path] = []
        self.skipped: list[tuple[str, str]] = []
        self._stems: dict[str, str] = {}
        self._jsonl: dict[str, IO[str]] = {}
        if save_json or save_img:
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

    def write(self, result: Results) -> None:
        stem = self._stem(result.image)
        if self.save_json:
            if result.frame is None:
                path = self.out / f"{stem}.json"
                path.write_text(result.to_json(indent=1))
                self.written.append(path)
            else:
                if result.image not in self._jsonl:
                    path = self.out / f"{stem}.jsonl"
                    self._jsonl[result.image] = path.open("w")
                    self.written.append(path)
                self._jsonl[result.image].write(result.to_json() + "\n")
        if self.save_img and result.original is not None:
            if result.frame is None:
                suffix = Path(result.image).suffix.lower()
                path = self.out / (stem + (suffix if suffix in IMAGE_SUFFIXES else ".jpg"))
            else:
                path = self.out / stem / f"{result.frame:06d}.jpg"
            write_image(path, result.plot())
            self.written.append(path)
        if self.save_labelme:
            self._write_labelme(result)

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
        self._jsonl.clear()

    def __enter__(self) -> PredictionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
