"""TeaShootDataset, collate and the DataLoader: what the training loop is fed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from yolopc import schema
from yolopc.data import dataset as dataset_module
from yolopc.data import transforms
from yolopc.data.dataset import (
    TeaShootDataset,
    build_dataloader,
    collate,
    seed_worker,
    unpack_sample,
)
from yolopc.data.formats import Shoots, format_yolo_rows, read_yolo_labels, write_dataset_yaml
from yolopc.data.imageio import ImageReadError, write_image
from yolopc.data.transforms import AugmentConfig, apply_matrix, letterbox_to_original

IMGSZ = 128
OFFSETS = {
    "bud_top": (0.5, 0.05),
    "leaf1_top": (0.9, 0.35),
    "leaf2_top": (0.1, 0.45),
    "leaf1_base": (0.5, 0.6),
    "leaf2_base": (0.5, 0.75),
    "picking_point": (0.5, 0.95),
}
"""Where each keypoint sits in its shoot's box, as fractions of the box's width and height."""


def make_shoots(*placed: tuple[str, list[float]]) -> Shoots:
    """Shoots from (class name, xyxy box) pairs; keypoints spread over the box, leaf1_base
    occluded, the others visible."""
    keypoints = []
    for name, (x1, y1, x2, y2) in placed:
        kpts = np.zeros((schema.NUM_KEYPOINTS, 3))
        for keypoint in schema.CLASS_KEYPOINTS[name]:
            fx, fy = OFFSETS[keypoint]
            visibility = schema.OCCLUDED if keypoint == "leaf1_base" else schema.VISIBLE
            kpts[schema.KEYPOINT_INDEX[keypoint]] = (
                x1 + fx * (x2 - x1), y1 + fy * (y2 - y1), visibility
            )
        keypoints.append(kpts)
    return Shoots.stack(
        [schema.CLASS_IDS[name] for name, _ in placed],
        [box for _, box in placed],
        keypoints,
        [None] * len(placed),
    )


FIXTURE = {
    # name: (width, height, shoots); sorted by name, as the dataset lists them
    "a_wide": (320, 240, make_shoots(("Bud1", [100, 60, 140, 140]), ("Bud2", [180, 70, 230, 170]))),
    "b_tall": (200, 300, make_shoots(("Bud2", [60, 90, 120, 210]))),
    "c_square": (256, 256, make_shoots(("Bud1", [20, 30, 60, 110]), ("Bud1", [150, 90, 190, 190]))),
    "d_empty": (240, 160, Shoots()),
    "e_unlabelled": (160, 240, None),
}


def write_dataset(root: Path, split: str = "train") -> Path:
    """Images (noise) and YOLO label files of FIXTURE in ``root``; returns its dataset.yaml."""
    rng = np.random.default_rng(0)
    for name, (width, height, shoots) in FIXTURE.items():
        image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        write_image(root / "images" / split / f"{name}.jpg", image)
        if shoots is not None:
            label = root / "labels" / split / f"{name}.txt"
            label.parent.mkdir(parents=True, exist_ok=True)
            label.write_text(format_yolo_rows(shoots, width, height))
    return write_dataset_yaml(root, schema.DEFAULT_EVAL_OKS_SIGMAS)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("tea"))


def index_of(name: str) -> int:
    return list(FIXTURE).index(name)


def test_sample_has_documented_shapes_and_dtypes(data):
    sample = TeaShootDataset(data, imgsz=IMGSZ)[index_of("a_wide")]

    assert sample["image"].shape == (3, IMGSZ, IMGSZ) and sample["image"].dtype == torch.float32
    assert 0.0 <= sample["image"].min() and sample["image"].max() <= 1.0
    assert sample["classes"].dtype == torch.int64 and sample["classes"].tolist() == [0, 1]
    assert sample["boxes"].shape == (2, 4) and sample["boxes"].dtype == torch.float32
    assert sample["keypoints"].shape == (2, schema.NUM_KEYPOINTS, 3)
    assert sample["keypoints"].dtype == torch.float32
    assert sample["path"].endswith("a_wide.jpg") and sample["orig_size"] == (240, 320)


def test_validation_sample_maps_back_to_the_label_file(data):
    dataset = TeaShootDataset(data, split="train", imgsz=IMGSZ)
    for name in ("a_wide", "b_tall", "c_square"):
        sample = dataset[index_of(name)]
        width, height, _ = FIXTURE[name]
        label = read_yolo_labels(dataset.info.label_dir("train") / f"{name}.txt", width, height)
        keypoints = sample["keypoints"].numpy().astype(np.float64)
        labelled = keypoints[..., 2] != schema.ABSENT
        back = letterbox_to_original(keypoints[..., :2], sample["ratio_pad"])
        np.testing.assert_allclose(back[labelled], label.keypoints[..., :2][labelled], atol=1e-3)
        np.testing.assert_array_equal(keypoints[..., 2], label.keypoints[..., 2])
        corners = sample["boxes"].numpy().reshape(-1, 2, 2)
        boxes = letterbox_to_original(corners, sample["ratio_pad"]).reshape(-1, 4)
        np.testing.assert_allclose(boxes, label.boxes, atol=1e-3)


def test_validation_loading_is_deterministic(data):
    first, second = TeaShootDataset(data, imgsz=IMGSZ), TeaShootDataset(data, imgsz=IMGSZ)
    for index in range(len(first)):
        a, b, again = first[index], second[index], first[index]
        for key in ("image", "classes", "boxes", "keypoints"):
            assert torch.equal(a[key], b[key]) and torch.equal(a[key], again[key])


def test_images_without_shoots_give_empty_targets(data):
    plain = TeaShootDataset(data, imgsz=IMGSZ)
    augmented = TeaShootDataset(data, imgsz=IMGSZ, augment=AugmentConfig(mosaic=0.0), seed=0)
    for name in ("d_empty", "e_unlabelled"):
        for sample in (plain[index_of(name)], augmented[index_of(name)]):
            assert sample["classes"].shape == (0,)
            assert sample["boxes"].shape == (0, 4)
            assert sample["keypoints"].shape == (0, schema.NUM_KEYPOINTS, 3)


def test_collate_stacks_images_and_concatenates_targets_with_batch_idx(data):
    dataset = TeaShootDataset(data, imgsz=IMGSZ)
    samples = [dataset[i] for i in range(len(dataset))]
    batch = collate(samples)

    counts = [len(s["classes"]) for s in samples]  # 2, 1, 2, 0, 0
    assert batch["images"].shape == (len(samples), 3, IMGSZ, IMGSZ)
    assert batch["batch_idx"].tolist() == [i for i, n in enumerate(counts) for _ in range(n)]
    assert batch["batch_idx"].dtype == torch.int64
    assert batch["classes"].shape == (sum(counts),)
    assert batch["boxes"].shape == (sum(counts), 4)
    assert batch["keypoints"].shape == (sum(counts), schema.NUM_KEYPOINTS, 3)
    for i, sample in enumerate(samples):
        assert torch.equal(batch["keypoints"][batch["batch_idx"] == i], sample["keypoints"])
    assert len(batch["paths"]) == len(batch["orig_sizes"]) == len(batch["ratio_pads"]) == 5


def test_malformed_label_file_raises_naming_file_and_line(tmp_path):
    write_dataset(tmp_path)
    label = tmp_path / "labels" / "train" / "b_tall.txt"
    label.write_text(label.read_text() + "1 0.5 0.5 0.1\n")

    with pytest.raises(ValueError, match=r"b_tall\.txt:2"):
        TeaShootDataset(tmp_path)


def test_unreadable_image_raises_naming_it(tmp_path):
    write_dataset(tmp_path)
    (tmp_path / "images" / "train" / "c_square.jpg").write_bytes(b"not a jpeg")
    dataset = TeaShootDataset(tmp_path, imgsz=IMGSZ)

    with pytest.raises(ImageReadError, match="c_square.jpg"):
        dataset[index_of("c_square")]


def only(**values: float) -> AugmentConfig:
    """An augmentation config with everything off but ``values``."""
    return dataclasses.replace(AugmentConfig.off(), **values)


def test_loader_flip_puts_keypoints_at_width_minus_x(data):
    plain = TeaShootDataset(data, imgsz=IMGSZ)
    flipped = TeaShootDataset(data, imgsz=IMGSZ, augment=only(fliplr=1.0))
    for index in range(3):
        expected, sample = plain[index]["keypoints"], flipped[index]["keypoints"]
        labelled = expected[..., 2] != schema.ABSENT
        assert torch.equal(sample[..., 2], expected[..., 2])
        torch.testing.assert_close(
            sample[..., 0][labelled], IMGSZ - expected[..., 0][labelled], atol=1e-3, rtol=0
        )
        assert torch.equal(flipped[index]["image"], plain[index]["image"].flip(-1))


def test_loader_affine_keypoints_land_where_the_matrix_says(data, monkeypatch):
    matrices = []

    def recording_affine(*args, **kwargs):
        image, shoots, matrix = transforms.random_affine(*args, **kwargs)
        matrices.append(matrix)
        return image, shoots, matrix

    monkeypatch.setattr(dataset_module, "random_affine", recording_affine)
    plain = TeaShootDataset(data, imgsz=IMGSZ)
    config = only(degrees=15, translate=0.05, scale=0.2, shear=3)
    augmented = TeaShootDataset(data, imgsz=IMGSZ, augment=config, seed=1)
    for index in range(3):
        sample = augmented[index]
        before = plain[index]["keypoints"].numpy().astype(np.float64)
        after = sample["keypoints"].numpy().astype(np.float64)
        assert after.shape == before.shape, "no shoot leaves the frame with these small ranges"
        labelled = after[..., 2] != schema.ABSENT
        expected = apply_matrix(before[..., :2], matrices[-1])
        np.testing.assert_allclose(after[..., :2][labelled], expected[labelled], atol=1e-3)
        np.testing.assert_array_equal(after[..., 2][labelled], before[..., 2][labelled])


def test_augment_switched_off_equals_validation_sample(data):
    plain = TeaShootDataset(data, imgsz=IMGSZ)
    off = TeaShootDataset(data, imgsz=IMGSZ, augment=AugmentConfig.off(), seed=0)
    for index in range(len(plain)):
        for key in ("image", "classes", "boxes", "keypoints"):
            assert torch.equal(off[index][key], plain[index][key])


def test_cached_dataset_gives_the_same_samples(data):
    plain = TeaShootDataset(data, imgsz=IMGSZ)
    cached = TeaShootDataset(data, imgsz=IMGSZ, cache=True)
    for index in range(len(plain)):
        assert torch.equal(cached[index]["image"], plain[index]["image"])
        assert torch.equal(cached[index]["keypoints"], plain[index]["keypoints"])


def test_augmented_samples_keep_keypoints_in_boxes_and_bud1_slots_empty(data):
    dataset = TeaShootDataset(data, imgsz=IMGSZ, augment=AugmentConfig(degrees=10), seed=0)
    not_owned = ~torch.tensor(schema.CLASS_KEYPOINT_MASK)
    shoots = 0
    for _ in range(4):
        for index in range(len(dataset)):
            sample = dataset[index]
            assert sample["image"].shape == (3, IMGSZ, IMGSZ) and sample["ratio_pad"] is None
            keypoints, boxes = sample["keypoints"], sample["boxes"]
            assert (keypoints[not_owned[sample["classes"]]] == 0).all()
            labelled = keypoints[..., 2] != schema.ABSENT
            x, y = keypoints[..., 0], keypoints[..., 1]
            inside = (
                (x >= boxes[:, None, 0] - 1e-3) & (x <= boxes[:, None, 2] + 1e-3)
                & (y >= boxes[:, None, 1] - 1e-3) & (y <= boxes[:, None, 3] + 1e-3)
            )
            assert inside[labelled].all()
            shoots += len(sample["classes"])
    assert shoots > 0


def test_seeded_loader_with_workers_is_reproducible(data):
    def first_batch(seed: int) -> dict:
        dataset = TeaShootDataset(data, imgsz=IMGSZ, augment=True, seed=seed)
        loader = build_dataloader(dataset, batch_size=5, shuffle=True, workers=2)
        return next(iter(loader))

    one, two, other = first_batch(3), first_batch(3), first_batch(4)
    assert one["paths"] == two["paths"]
    assert torch.equal(one["images"], two["images"])
    assert torch.equal(one["keypoints"], two["keypoints"])
    assert not torch.equal(one["images"], other["images"])


class RandomDraws(TeaShootDataset):
    """Yields one draw of the augmentation RNG per item."""

    def __getitem__(self, index: int) -> float:
        return float(self.rng.random())


def test_seed_worker_gives_each_worker_its_own_reproducible_rng(data):
    def draws() -> list[float]:
        generator = torch.Generator().manual_seed(0)
        loader = torch.utils.data.DataLoader(
            RandomDraws(data, seed=0), batch_size=None, num_workers=2,
            worker_init_fn=seed_worker, generator=generator,
        )
        return list(loader)

    first = draws()
    assert first[0] != first[1], "items 0 and 1 come from different workers"
    assert draws() == first


def test_unpack_sample_returns_bgr_image_and_shoots(data):
    sample = TeaShootDataset(data, imgsz=IMGSZ)[index_of("a_wide")]
    image, shoots = unpack_sample(sample)

    assert image.shape == (IMGSZ, IMGSZ, 3) and image.dtype == np.uint8
    rgb = image[..., ::-1].transpose(2, 0, 1) / 255
    np.testing.assert_allclose(rgb, sample["image"].numpy(), atol=0.5 / 255)
    np.testing.assert_allclose(shoots.keypoints, sample["keypoints"].numpy())


def test_auto_workers_keep_small_machines_single_process(data, monkeypatch):
    assert [dataset_module.auto_workers(n) for n in (1, 2, 3, 4, 16, 64)] == [0, 0, 1, 2, 8, 8]
    monkeypatch.setattr(dataset_module, "auto_workers", lambda cores=None: 0)
    loader = build_dataloader(TeaShootDataset(data, "train", 64), 2, workers=-1)
    assert loader.num_workers == 0
