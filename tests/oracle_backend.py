"""A stand-in deployment backend that answers every image with its own labels, for tests of
what happens around the network: post-processing, mapping to original pixels, scoring."""

import numpy as np

from yolopc import schema
from yolopc.data.dataset import TeaShootDataset

NC, K = schema.NUM_CLASSES, schema.NUM_KEYPOINTS


class OracleBackend:
    """Answers every image with its own labels as decoded rows (B, N, 5 + C + 3K) in
    letterboxed pixels, optionally shifted right by ``shift`` of each box's width. The loader
    must visit ``dataset`` in order (no shuffling)."""

    num_classes = NC
    dynamic = False

    def __init__(self, dataset: TeaShootDataset, shift: float = 0.0) -> None:
        self.samples = [dataset[i] for i in range(len(dataset))]
        self.imgsz = dataset.imgsz
        self.seen, self.shift = 0, shift

    def __call__(self, images: np.ndarray) -> np.ndarray:
        rows = np.zeros((len(images), 8, 5 + NC + 3 * K), np.float32)
        for b in range(len(images)):
            sample = self.samples[self.seen + b]
            for n, (cls, box, kpts) in enumerate(zip(sample["classes"], sample["boxes"],
                                                     sample["keypoints"])):
                box = box.numpy().copy()
                box[[0, 2]] += self.shift * (box[2] - box[0])
                rows[b, n, :4], rows[b, n, 4], rows[b, n, 5 + int(cls)] = box, 1.0, 1.0
                kpt = kpts.numpy().copy()
                kpt[:, 2] = (kpt[:, 2] > 0).astype(np.float32)
                rows[b, n, 5 + NC:] = kpt.reshape(-1)
        self.seen += len(images)
        return rows
