"""One image's detected shoots: the type that inference, evaluation and the metrics share."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from yolopc import schema


@dataclass
class Detections:
    """The shoots detected in one image, highest score first where post-processing made them.

    - ``classes``: (M,) int64 grade ids (0 Bud1, 1 Bud2)
    - ``scores``: (M,) float64 confidences in [0, 1] (objectness x class probability)
    - ``boxes``: (M, 4) float64 xyxy pixels
    - ``keypoints``: (M, K, 3) float64 ``(x, y, confidence)``, pixels and 0-1; the slots that
      the grade does not own are zero (the metrics ignore them either way)

    Pixels are those of the image the detections were mapped to: the network's letterboxed
    input straight out of post-processing, the original image after
    :func:`~yolopc.inference.postprocess.scale_to_original`.
    """

    classes: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    scores: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.float64))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float64))
    keypoints: np.ndarray = field(
        default_factory=lambda: np.zeros((0, schema.NUM_KEYPOINTS, 3), np.float64))

    def __len__(self) -> int:
        return len(self.classes)

    def select(self, keep: np.ndarray) -> Detections:
        """The detections where the boolean or index array ``keep`` says so (as
        ``Shoots.select``)."""
        return Detections(self.classes[keep], self.scores[keep], self.boxes[keep],
                          self.keypoints[keep])
