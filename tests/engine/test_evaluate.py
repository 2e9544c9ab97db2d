"""Evaluation of deployment backends (``evaluate_backend``): an exported model's decoded rows
go through the same post-processing, mapping to original pixels and scoring as training's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from yolopc import schema
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.engine.evaluate import evaluate_backend, split_decoded

NC, K = schema.NUM_CLASSES, schema.NUM_KEYPOINTS
IMGSZ = 128


@pytest.fixture(scope="module")
def dataset(synthetic_dataset):
    return synthetic_dataset


class OracleBackend:
    """Answers every image with its own labels as decoded rows (B, N, 5 + C + 3K) in
    letterboxed pixels, optionally shifted right by ``shift`` of each box's width."""

    num_classes = NC

    def __init__(self, dataset: TeaShootDataset, shift: float = 0.0) -> None:
        self.samples = [dataset[i] for i in range(len(dataset))]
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


def test_a_backend_that_answers_the_labels_scores_perfectly(dataset):
    split = TeaShootDataset(dataset, "train", IMGSZ)
    loader = build_dataloader(split, 2, workers=0)
    metrics = evaluate_backend(OracleBackend(split), loader, progress=False)
    assert metrics["box_AP50"] == pytest.approx(1.0)
    assert metrics["pose_AP50"] == pytest.approx(1.0)
    assert metrics["NME"] < 1e-4  # float32 round trip through the letterbox


def test_boxes_off_by_most_of_their_width_are_not_found(dataset):
    split = TeaShootDataset(dataset, "train", IMGSZ)
    loader = build_dataloader(split, 2, workers=0)
    metrics = evaluate_backend(OracleBackend(split, shift=0.6), loader, progress=False)
    assert metrics["box_AP50"] < 0.2


def test_split_decoded_follows_the_export_layout():
    rows = torch.arange(2 * 3 * (5 + NC + 3 * K), dtype=torch.float32).view(2, 3, -1)
    decoded = split_decoded(rows, NC)
    assert decoded["boxes"].shape == (2, 3, 4) and decoded["objectness"].shape == (2, 3)
    assert decoded["class_scores"].shape == (2, 3, NC)
    assert decoded["keypoints"].shape == (2, 3, K, 3)
    assert decoded["keypoints"][0, 0, 0, 0] == 5 + NC  # the first keypoint x follows the classes
    with pytest.raises(ValueError, match="values per row"):
        split_decoded(rows[..., :-1], NC)
