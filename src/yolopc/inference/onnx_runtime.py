"""Run a yolopc ONNX file with ONNX Runtime; needs only numpy and onnxruntime (no torch).

The file is one written by :func:`yolopc.export.onnx.export_onnx`: input ``images``
(B, 3, H, W) float32 in 0-1, output ``predictions`` (B, N, 5 + C + 3K) float32 laid out per row
as ``x1, y1, x2, y2`` (pixels), objectness, C class scores, then K x (x px, y px, conf), before
NMS. Its metadata (class and keypoint names, class keypoints, anchors, strides, image size)
travels in the file and is parsed back into :attr:`OnnxPoseModel.metadata`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

REQUIRED_KEYS = (
    "yolopc_version", "class_names", "keypoint_names", "class_keypoints", "anchors", "strides",
    "imgsz", "dynamic",
)
_JSON_KEYS = ("class_names", "keypoint_names", "class_keypoints", "anchors", "strides",
              "dynamic", "model_config")
_INT_KEYS = ("imgsz", "batch")
MULTIPLE = 64
"""Image sides of a dynamic model must be multiples of the largest stride."""


def parse_metadata(raw: dict[str, str], source: str = "model") -> dict[str, Any]:
    """yolopc ``metadata_props`` strings -> values (JSON lists and dicts, ints, bools)."""
    missing = [key for key in REQUIRED_KEYS if key not in raw]
    if missing:
        raise ValueError(f"{source}: not a yolopc ONNX file (metadata lacks {', '.join(missing)}); "
                         "export it with `yolopc export` or yolopc.export.onnx.export_onnx")
    metadata: dict[str, Any] = dict(raw)
    try:
        for key in _JSON_KEYS:
            if key in raw:
                metadata[key] = json.loads(raw[key])
        for key in _INT_KEYS:
            if key in raw:
                metadata[key] = int(raw[key])
    except ValueError as error:
        raise ValueError(f"{source}: bad yolopc metadata ({error})") from None
    return metadata


class OnnxPoseModel:
    """A yolopc ONNX file run by ONNX Runtime; needs only numpy and onnxruntime.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads (None: ONNX Runtime's default, all cores).
        providers: execution providers in order of preference (default: the CPU).

    Raises:
        ValueError: naming the file, when it is missing, not ONNX, or not a yolopc export.
    """

    def __init__(self, path: str | Path, threads: int | None = None,
                 providers: list[str] | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"{self.path}: no such ONNX file")
        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = int(threads)
        try:
            self.session = ort.InferenceSession(
                str(self.path), options, providers=providers or ["CPUExecutionProvider"])
        except Exception as error:  # ONNX Runtime raises its own exception types
            first_line = (str(error).strip().splitlines() or [type(error).__name__])[0]
            raise ValueError(f"{self.path}: not a readable ONNX model ({first_line})") from None
        raw = dict(self.session.get_modelmeta().custom_metadata_map)
        self.metadata: dict[str, Any] = parse_metadata(raw, str(self.path))
        self.imgsz: int = int(self.metadata["imgsz"])
        self.dynamic: bool = bool(self.metadata["dynamic"])
        model_input = self.session.get_inputs()[0]
        self.input_name: str = model_input.name
        self.output_name: str = self.session.get_outputs()[0].name
        batch = model_input.shape[0]
        self.batch: int | None = None if self.dynamic or not isinstance(batch, int) else batch

    @property
    def class_names(self) -> list[str]:
        return list(self.metadata["class_names"])

    @property
    def keypoint_names(self) -> list[str]:
        return list(self.metadata["keypoint_names"])

    @property
    def num_classes(self) -> int:
        return len(self.metadata["class_names"])

    @property
    def num_outputs(self) -> int:
        """Values per prediction row: 5 + C + 3K."""
        return 5 + len(self.class_names) + 3 * len(self.keypoint_names)

    def _check(self, images: np.ndarray) -> np.ndarray:
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[0] == 0:
            raise ValueError(f"{self.path.name}: expected images (B, 3, H, W) with B >= 1, got "
                             f"shape {images.shape}")
        h, w = images.shape[2:]
        if self.dynamic:
            if h <= 0 or w <= 0 or h % MULTIPLE or w % MULTIPLE:
                raise ValueError(f"{self.path.name}: image height and width must be positive "
                                 f"multiples of {MULTIPLE}, got {h} x {w}")
        elif (h, w) != (self.imgsz, self.imgsz):
            raise ValueError(f"{self.path.name} was exported for {self.imgsz} x {self.imgsz} "
                             f"images (static shape), got {h} x {w}; resize or letterbox them, "
                             "or export with dynamic=True")
        return np.ascontiguousarray(images, dtype=np.float32)

    def _run(self, images: np.ndarray) -> np.ndarray:
        (out,) = self.session.run([self.output_name], {self.input_name: images})
        return np.asarray(out, dtype=np.float32)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """images (B, 3, H, W) float32 0-1 -> predictions (B, N, 5 + C + 3K) float32.

        A static model runs a batch larger or smaller than its exported one in chunks of that
        size (the last one padded with zeros, the padding dropped).
        """
        images = self._check(images)
        if self.batch is None or images.shape[0] == self.batch:
            return self._run(images)
        parts = []
        for start in range(0, images.shape[0], self.batch):
            chunk = images[start : start + self.batch]
            n = chunk.shape[0]
            if n < self.batch:
                pad = np.zeros((self.batch - n, *chunk.shape[1:]), dtype=np.float32)
                chunk = np.concatenate((chunk, pad))
            parts.append(self._run(chunk)[:n])
        return np.concatenate(parts)
