"""Test-time flip: a backend that also sees every image mirrored left to right.

Tea keypoints have no left or right (``flip_idx`` is the identity), so a mirrored image's
predictions, mirrored back, are candidates for the same shoots: they go through NMS beside the
image's own, and with keypoint fusion (``fuse_keypoints``) the two views vote on each kept
shoot's keypoints. The network runs twice per image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from yolopc import schema


def unflip_rows(rows: np.ndarray, width: float, num_classes: int = schema.NUM_CLASSES
                ) -> np.ndarray:
    """Decoded rows of a mirrored input -> rows in the input's own pixels.

    rows: (B, N, 5 + C + 3K) xyxy pixels, objectness, C class scores, K x (x, y, conf);
    width: the input's width in pixels. x becomes ``width - x`` (the two box corners swap)."""
    out = rows.copy()
    out[..., 0], out[..., 2] = width - rows[..., 2], width - rows[..., 0]
    out[..., 5 + num_classes::3] = width - rows[..., 5 + num_classes::3]
    return out


class FlipAugmented:
    """Wraps a backend (images (B, 3, S, S) float32 0-1 -> decoded rows (B, N, NO)) so that it
    returns (B, 2N, NO): the rows of the images, then those of the mirrored images mapped
    back. Every other attribute (``imgsz``, ``num_classes``...) is the wrapped backend's."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend

    def __getattr__(self, name: str) -> Any:
        if name == "backend":  # not set yet (copying): no recursion
            raise AttributeError(name)
        return getattr(self.backend, name)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        own = np.asarray(self.backend(images))
        mirrored = np.asarray(self.backend(np.ascontiguousarray(images[..., ::-1])))
        num_classes = int(getattr(self.backend, "num_classes", schema.NUM_CLASSES))
        return np.concatenate([own, unflip_rows(mirrored, images.shape[-1], num_classes)], 1)
