"""Evaluation on a split: inference, post-processing, metrics (DESIGN.md section 4).

Predictions are mapped back to the original image pixels and scored against the split's COCO
file (``annotations/{split}.json``: the same ground truth pycocotools reads, with lighting and
occlusion attributes); where a dataset has no COCO file, against its YOLO labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from yolopc import schema
from yolopc.data.formats import Shoots
from yolopc.data.transforms import letterbox_to_original
from yolopc.engine.train import autocast_for
from yolopc.inference.postprocess import Detections, postprocess, scale_to_original
from yolopc.metrics.breakdown import Evaluator
from yolopc.metrics.coco_files import load_coco_ground_truth
from yolopc.metrics.detection import Predictions
from yolopc.models.codec import PoseCodec
from yolopc.progress import progress_bar


def _predictions(detections: Detections) -> Predictions:
    return Predictions(
        classes=detections.classes.cpu().numpy().astype(np.int64),
        scores=detections.scores.cpu().numpy().astype(np.float64),
        boxes=detections.boxes.cpu().numpy().astype(np.float64),
        keypoints=detections.keypoints.cpu().numpy().astype(np.float64))


def _loader_ground_truth(batch: dict[str, Any], b: int) -> Shoots:
    """The loader's labels of image ``b`` of a batch, mapped back to original pixels."""
    keep = batch["batch_idx"] == b
    ratio_pad = batch["ratio_pads"][b]
    boxes = letterbox_to_original(batch["boxes"][keep].cpu().numpy().reshape(-1, 2, 2),
                                  ratio_pad).reshape(-1, 4)
    keypoints = batch["keypoints"][keep].cpu().numpy().astype(np.float64)
    labelled = keypoints[..., 2] > 0
    keypoints[..., :2] = np.where(labelled[..., None],
                                  letterbox_to_original(keypoints[..., :2], ratio_pad), 0.0)
    classes = batch["classes"][keep].cpu().numpy().astype(np.int64)
    return Shoots(classes, boxes, keypoints, np.full(len(classes), np.nan))


def coco_ground_truth(dataset: Any) -> dict[str, Any] | None:
    """File name -> ``CocoImage`` of the split's COCO file, or None when there is none."""
    info, split = getattr(dataset, "info", None), getattr(dataset, "split", None)
    if info is None or split is None or not info.coco_path(split).is_file():
        return None
    return {image.file_name: image for image in load_coco_ground_truth(info.coco_path(split))
            .values()}


@torch.no_grad()
def predict_batches(model: nn.Module, loader: torch.utils.data.DataLoader,
                    device: torch.device, conf: float = 0.001, iou: float = 0.65,
                    max_det: int = 300, bf16: bool = False, progress: bool = True):
    """Yield ``(batch, detections in original pixels per image)`` for every batch."""
    model.eval()
    codec = PoseCodec(model.strides.tolist(), model.anchors)
    for batch in progress_bar(loader, desc="evaluating", unit="batch", enabled=progress,
                      dynamic_ncols=True):
        images = batch["images"].to(device)
        with autocast_for(device, bf16, amp=True):
            raw = model(images)
        detections = postprocess(codec.decode([r.float() for r in raw]), conf, iou, max_det)
        mapped = [scale_to_original(d.to("cpu"), rp.ratio, rp.pad)
                  for d, rp in zip(detections, batch["ratio_pads"])]
        yield batch, mapped


def evaluate(model: nn.Module, loader: torch.utils.data.DataLoader, device: torch.device,
             conf: float = 0.001, iou: float = 0.65, max_det: int = 300,
             sigmas: Sequence[float] = schema.DEFAULT_EVAL_OKS_SIGMAS, bf16: bool = False,
             progress: bool = True) -> dict[str, Any]:
    """Box and pose metrics of ``model`` on the loader's split (a validation loader: no
    augmentation, so that every sample carries its ``ratio_pad``)."""
    ground_truth = coco_ground_truth(loader.dataset)
    evaluator = Evaluator(sigmas=sigmas, max_detections=max_det)
    for batch, detections in predict_batches(model, loader, device, conf, iou, max_det, bf16,
                                             progress):
        for b, dets in enumerate(detections):
            name = Path(batch["paths"][b]).name
            coco = ground_truth.get(name) if ground_truth is not None else None
            gt = coco.shoots if coco is not None else _loader_ground_truth(batch, b)
            lighting = coco.lighting if coco is not None else None
            evaluator.update(gt, _predictions(dets), image_id=name, lighting=lighting)
    return evaluator.compute()
