"""A stand-in backend that finds a white square, for tests of what happens around the network:
letterboxing, the mapping back to source pixels, reduced-scale decoding."""

import numpy as np


class WhiteSquareBackend:
    """Finds the white pixels of each letterboxed input and reports their bounding box as one
    Bud2 with all keypoints at the box's corners and centre, so that the predictor's letterbox
    and its mapping back can be checked against where the square really is."""

    def __init__(self, imgsz: int = 128) -> None:
        self.imgsz = imgsz
        self.batches: list[int] = []

    def __call__(self, images: np.ndarray) -> np.ndarray:
        self.batches.append(len(images))
        rows = []
        for image in images:
            ys, xs = np.nonzero(image.min(axis=0) > 0.9)
            if len(xs) == 0:
                rows.append([np.zeros(5 + 2 + 18, np.float32)])
                continue
            x1, y1, x2, y2 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            keypoints = [(cx, y1), (x2, cy), (x2, y2), (cx, cy), (x1, y2), (cx, y2)]
            kpts = [v for x, y in keypoints for v in (x, y, 0.9)]
            rows.append([np.array([x1, y1, x2, y2, 0.95, 0.05, 0.95, *kpts], np.float32)])
        return np.stack([np.stack(r) for r in rows])


def square_image(width: int, height: int, box: tuple[int, int, int, int]) -> np.ndarray:
    image = np.full((height, width, 3), 40, np.uint8)
    x1, y1, x2, y2 = box
    image[y1:y2, x1:x2] = 255
    return image
