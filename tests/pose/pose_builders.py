"""Hand-built keypoint arrays for the pose tests."""

import numpy as np

from yolopc import schema


def keypoints(conf: dict[str, float] | None = None, **points: tuple[float, float]) -> np.ndarray:
    """(6, 3): the named points at confidence 1 (or ``conf[name]``), other slots NaN, conf 0."""
    array = np.full((schema.NUM_KEYPOINTS, 3), np.nan)
    array[:, 2] = 0.0
    for name, (x, y) in points.items():
        array[schema.KEYPOINT_INDEX[name]] = (x, y, (conf or {}).get(name, 1.0))
    return array
