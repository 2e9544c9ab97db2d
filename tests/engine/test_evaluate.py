"""Evaluation of deployment backends (``evaluate_backend``): an exported model's decoded rows
go through the same post-processing, mapping to original pixels and scoring as training's."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from oracle_backend import OracleBackend
from yolopc import schema
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.engine.evaluate import evaluate_backend, split_depth_maps

NC, K = schema.NUM_CLASSES, schema.NUM_KEYPOINTS
IMGSZ = 128


@pytest.fixture(scope="module")
def dataset(synthetic_dataset):
    return synthetic_dataset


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


def test_rows_of_another_layout_are_refused_naming_the_layout(dataset):
    split = TeaShootDataset(dataset, "train", IMGSZ)
    oracle = OracleBackend(split)

    def short_rows(images: np.ndarray) -> np.ndarray:
        return oracle(images)[..., :-1]

    with pytest.raises(ValueError, match=r"expected \(B, N, 25\)"):
        evaluate_backend(short_rows, build_dataloader(split, 2, workers=0), progress=False)


def test_depth_maps_of_the_dataset_give_the_picking_point_in_mm(dataset):
    split = TeaShootDataset(dataset, "train", IMGSZ)
    depth = split_depth_maps(split.info, "train")
    assert depth.folder == dataset / "depth" / "train" and depth.camera["fx"] > 0
    loader = build_dataloader(split, 2, workers=0)
    metrics = evaluate_backend(OracleBackend(split), loader, progress=False, depth=depth)
    px, mm = metrics["picking_point_px"], metrics["picking_point_mm"]
    assert mm["count"] == px["count"] == metrics["instances"] > 0
    assert mm["no_depth"] == 0 and mm["median"] < 0.01  # the labels' own picking points
    assert metrics["per_class"]["Bud1"]["picking_point_mm"]["count"] > 0
    without = evaluate_backend(OracleBackend(split), build_dataloader(split, 2, workers=0),
                               progress=False)
    assert without["picking_point_mm"]["count"] == 0


def test_a_depth_map_of_another_size_is_an_error_naming_it(dataset, tmp_path):
    split = TeaShootDataset(dataset, "train", IMGSZ)
    cv2.imwrite(str(tmp_path / "tea_00000_depth.png"), np.full((10, 12), 500, np.uint16))
    depth = split_depth_maps(split.info, "train", depth=tmp_path)
    with pytest.raises(ValueError, match=r"tea_00000_depth\.png: depth map is 12x10"):
        evaluate_backend(OracleBackend(split), build_dataloader(split, 2, workers=0),
                         progress=False, depth=depth)


def test_depth_lookup_defaults_and_overrides(dataset, tmp_path):
    info = TeaShootDataset(dataset, "train", IMGSZ).info
    assert split_depth_maps(info, "val") is None  # no depth/val/: nothing to measure in mm
    (tmp_path / "cam.json").write_text('{"fx": 1, "fy": 2, "cx": 3, "cy": 4}')
    override = split_depth_maps(info, "train", depth=tmp_path, camera=tmp_path / "cam.json")
    assert override.folder == tmp_path and override.camera["fy"] == 2
    with pytest.raises(FileNotFoundError, match="no such folder of depth maps"):
        split_depth_maps(info, "val", camera=tmp_path / "cam.json")
    with pytest.raises(FileNotFoundError, match="no camera intrinsics"):
        split_depth_maps(info, "train", camera=tmp_path / "missing.json")


def test_val_and_predict_give_the_same_detections_of_one_checkpoint(dataset, tmp_path):
    """``yolopc val`` scores what ``yolopc predict`` returns: the same checkpoint through the
    predictor and through the evaluation path gives the same shoots, in the same pixels
    (exactly with the predictor's backend, as ``val --dtype`` and ``.onnx`` run it; to float
    rounding through the unfused network that training validates)."""
    from yolopc.api import YOLOPC
    from yolopc.engine.evaluate import backend_batches, predict_batches
    from yolopc.inference.predictor import Predictor, TorchBackend

    torch.manual_seed(0)
    model = YOLOPC.from_preset("yolo-pc-n")
    for conv in model.model.head.det:  # a network that answers: objectness about 0.5
        conv.bias.data.view(3, -1)[:, 4] = 0.0
    model.imgsz = IMGSZ
    split = TeaShootDataset(dataset, "train", IMGSZ)
    backend = TorchBackend(model.model, IMGSZ)
    options = {"conf": 0.05, "iou": 0.5, "max_det": 30}
    predicted = {result.image: result.shoots for result in Predictor(
        backend, kpt_conf=0.0, batch=4, keep_images=False, **options)(
            [str(p) for p in split.images])}
    loader = build_dataloader(split, 4, workers=0)
    seen = 0
    for batch, found in backend_batches(backend, loader, progress=False, **options):
        for path, detections in zip(batch["paths"], found):
            shoots = predicted[str(path)]
            assert len(detections) == len(shoots) > 5
            for key in ("classes", "scores", "boxes", "keypoints"):
                np.testing.assert_array_equal(getattr(detections, key), getattr(shoots, key))
            seen += 1
    assert seen == len(split)
    for batch, found in predict_batches(model.model, loader, torch.device("cpu"),
                                        progress=False, **options):
        for path, detections in zip(batch["paths"], found):
            shoots = predicted[str(path)]
            best = min(len(shoots), 5)  # the highest scores: far from any tie
            np.testing.assert_allclose(detections.boxes[:best], shoots.boxes[:best], atol=1e-3)
            np.testing.assert_array_equal(detections.classes[:best], shoots.classes[:best])
