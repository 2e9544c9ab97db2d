"""One split of a converted dataset as letterboxed, optionally augmented, training samples.

A sample is a dict:

- ``image``: (3, S, S) float32 RGB in 0..1, S = ``imgsz``
- ``classes``: (N,) int64 class ids
- ``boxes``: (N, 4) float32 xyxy pixels of ``image``
- ``keypoints``: (N, 6, 3) float32 (x, y pixels, visibility); absent slots all zero
- ``path``: the image file, ``orig_size``: its (h, w)
- ``ratio_pad``: the :class:`~yolopc.data.transforms.RatioPad` mapping ``image`` back to the
  file; None for augmented samples, whose geometry is random

:func:`collate` batches samples for the training loop; :func:`build_dataloader` wraps both.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from yolopc.data.formats import Shoots, image_files, load_dataset_yaml, read_yolo_labels
from yolopc.data.imageio import read_image
from yolopc.data.transforms import (
    AugmentConfig,
    RatioPad,
    horizontal_flip,
    hsv_augment,
    mosaic,
    pad_to_square,
    random_affine,
    resize_long_side,
    scale_matrix,
    vertical_flip,
    warp_shoots,
)


class LoadedImage(NamedTuple):
    """An image resized so its longer side is ``imgsz``, with its shoots in its pixels."""

    image: np.ndarray
    """(h, w, 3) uint8 BGR."""
    shoots: Shoots
    ratio: tuple[float, float]
    """(x, y) ratio of resized to original pixels."""
    orig_size: tuple[int, int]
    """(h, w) of the image file."""


class TeaShootDataset(Dataset):
    """The images and YOLO-pose labels of one split, as samples described in the module docstring.

    Args:
        data: ``dataset.yaml`` or the folder holding it.
        split: ``train``, ``val`` or ``test``.
        imgsz: side of the square samples, pixels.
        augment: False for deterministic letterboxing (validation); True for the default
            :class:`AugmentConfig` (mosaic, affine, HSV, flips), or a config of your own.
        cache: keep the resized images in memory after reading them once, up front.
        seed: seed of the augmentation RNG (workers reseed it, see :func:`seed_worker`).

    Every label file is parsed up front: a malformed one raises ``ValueError`` naming the file
    and line. An image that cannot be read raises ``ImageReadError`` naming it.

    Attributes:
        images: the split's image files, sorted by name.
        labels: per image, its shoots in normalised (0-1) coordinates.
    """

    def __init__(
        self,
        data: str | Path,
        split: str = "train",
        imgsz: int = 640,
        augment: bool | AugmentConfig = False,
        cache: bool = False,
        seed: int | None = None,
    ) -> None:
        self.info = load_dataset_yaml(Path(data))
        self.split = split
        self.imgsz = imgsz
        if augment is True:
            augment = AugmentConfig()
        self.augment: AugmentConfig | None = augment if isinstance(augment, AugmentConfig) else None
        self.seed = seed
        self.rng = np.random.default_rng(seed)

        image_dir = self.info.image_dir(split)
        self.images: list[Path] = image_files(image_dir)
        if not self.images:
            raise FileNotFoundError(f"{image_dir}: no images in split {split!r}")
        label_dir = self.info.label_dir(split)
        # Read at a 1 x 1 "image size": the coordinates stay normalised until an image is loaded.
        self.labels: list[Shoots] = [
            read_yolo_labels(label_dir / f"{path.stem}.txt", 1, 1) for path in self.images
        ]
        self._cache = [self._read(i) for i in range(len(self))] if cache else None

    def __len__(self) -> int:
        return len(self.images)

    def reseed(self, seed: int) -> None:
        """Restart the augmentation RNG from ``seed``."""
        self.rng = np.random.default_rng(seed)

    def _read(self, index: int) -> tuple[np.ndarray, tuple[float, float], tuple[int, int]]:
        """The resized image, its (x, y) ratio to the file's pixels and the file's (h, w)."""
        image = read_image(self.images[index])
        orig_size = image.shape[:2]
        image, _, ratio = resize_long_side(image, Shoots(), self.imgsz)
        return image, ratio, orig_size

    def load_resized(self, index: int) -> LoadedImage:
        """Image ``index`` with its longer side ``imgsz`` and its shoots in those pixels."""
        cached = self._cache is not None
        image, ratio, orig_size = self._cache[index] if cached else self._read(index)
        height, width = image.shape[:2]
        shoots = warp_shoots(self.labels[index], scale_matrix(width, height), (0, 0, width, height))
        return LoadedImage(image, shoots, ratio, orig_size)

    def __getitem__(self, index: int) -> dict[str, Any]:
        loaded = self.load_resized(index)
        if self.augment is None:
            image, shoots, pad = pad_to_square(loaded.image, loaded.shoots, self.imgsz)
            ratio_pad = RatioPad(loaded.ratio, pad)
        else:
            image, shoots = self._augmented(loaded)
            ratio_pad = None
        rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)
        return {
            "image": torch.from_numpy(np.ascontiguousarray(rgb)).float().div_(255),
            "classes": torch.from_numpy(shoots.classes).long(),
            "boxes": torch.from_numpy(shoots.boxes).float(),
            "keypoints": torch.from_numpy(shoots.keypoints).float(),
            "path": str(self.images[index]),
            "orig_size": loaded.orig_size,
            "ratio_pad": ratio_pad,
        }

    def _augmented(self, loaded: LoadedImage) -> tuple[np.ndarray, Shoots]:
        """Mosaic (or letterbox) and random affine, then HSV and flips, as ``self.augment`` says."""
        config = self.augment
        affine = {
            "degrees": config.degrees,
            "translate": config.translate,
            "scale": config.scale,
            "shear": config.shear,
        }
        if self.rng.random() < config.mosaic:
            others = [self.load_resized(int(i)) for i in self.rng.integers(0, len(self), 3)]
            tiles = [(tile.image, tile.shoots) for tile in (loaded, *others)]
            image, shoots = mosaic(tiles, self.imgsz, self.rng, **affine)
        else:
            image, shoots, _ = pad_to_square(loaded.image, loaded.shoots, self.imgsz)
            image, shoots, _ = random_affine(image, shoots, self.rng, **affine)
        image = hsv_augment(image, self.rng, config.hsv_h, config.hsv_s, config.hsv_v)
        if self.rng.random() < config.fliplr:
            image, shoots = horizontal_flip(image, shoots)
        if self.rng.random() < config.flipud:
            image, shoots = vertical_flip(image, shoots)
        return image, shoots


def unpack_sample(sample: dict[str, Any]) -> tuple[np.ndarray, Shoots]:
    """A sample back as an (S, S, 3) uint8 BGR image and its :class:`Shoots` (for drawing)."""
    rgb = (sample["image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    count = len(sample["classes"])
    shoots = Shoots(
        sample["classes"].numpy().astype(np.int64),
        sample["boxes"].numpy().astype(np.float64),
        sample["keypoints"].numpy().astype(np.float64),
        np.full(count, np.nan),
    )
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), shoots


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch samples: ``images`` (B, 3, S, S); targets of all images concatenated.

    ``batch_idx`` (N,) int64 says which image each of the N shoots belongs to; ``classes``
    (N,), ``boxes`` (N, 4) and ``keypoints`` (N, 6, 3) as in a sample; ``paths``,
    ``orig_sizes`` and ``ratio_pads`` are lists of length B.
    """
    counts = torch.tensor([len(s["classes"]) for s in samples], dtype=torch.int64)
    return {
        "images": torch.stack([s["image"] for s in samples]),
        "batch_idx": torch.repeat_interleave(torch.arange(len(samples)), counts),
        "classes": torch.cat([s["classes"] for s in samples]),
        "boxes": torch.cat([s["boxes"] for s in samples]),
        "keypoints": torch.cat([s["keypoints"] for s in samples]),
        "paths": [s["path"] for s in samples],
        "orig_sizes": [s["orig_size"] for s in samples],
        "ratio_pads": [s["ratio_pad"] for s in samples],
    }


def seed_worker(worker_id: int) -> None:
    """``worker_init_fn``: seed each worker's RNGs from the seed PyTorch gave that worker.

    PyTorch derives that seed from the loader's generator, so a seeded loader augments the same
    way on every run, differently in every worker and epoch.
    """
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)
    dataset = torch.utils.data.get_worker_info().dataset
    if isinstance(dataset, TeaShootDataset):
        dataset.reseed(seed)


def auto_workers(cores: int | None = None) -> int:
    """Loader processes for ``workers=-1``: none on a machine with 2 or fewer cores, where
    workers compete with the training threads (an epoch of the demo's folder: 46.5 s with none,
    53 s with two), else half the cores, at most 8."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
    return 0 if cores <= 2 else min(8, cores // 2)


def build_dataloader(
    dataset: Dataset,
    batch_size: int = 16,
    shuffle: bool = False,
    workers: int = 0,
    seed: int | None = None,
    drop_last: bool = False,
    sampler: Sampler | None = None,
) -> DataLoader:
    """A DataLoader yielding :func:`collate` batches, with ``workers`` processes (-1:
    :func:`auto_workers`).

    ``seed`` (default: the dataset's) fixes the shuffle order and the workers' augmentation;
    ``sampler`` (e.g. a DistributedSampler) replaces ``shuffle``.
    """
    if workers < 0:
        workers = auto_workers()
    if seed is None:
        seed = getattr(dataset, "seed", None)
    generator = None
    if seed is not None:
        generator = torch.Generator()
        generator.manual_seed(seed)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle if sampler is None else False,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate,
        worker_init_fn=seed_worker,
        generator=generator,
        pin_memory=torch.cuda.is_available(),
        drop_last=drop_last,
    )
