"""Run each model over a split once and keep what the report needs: the metrics, every image's
ground truth and detections, the precision curves, and the matched pairs of shoots.

Pairs are matched as the grade confusion matches them (:mod:`yolopc.metrics.confusion`):
class-agnostic, at the model's operating confidence (``box_conf``, the best-F1 confidence of
``yolopc val``), each detection in descending score taking the unmatched ground truth of any
grade with the highest IoU at or above 0.5.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from yolopc.data.formats import Shoots
from yolopc.detections import Detections
from yolopc.metrics.breakdown import Evaluator
from yolopc.metrics.matching import box_iou, match_greedy

PAIR_IOU = 0.5
GFLOPS_SIZE = 640
"""The input size the GFLOPs are counted at, as the paper's Tables 3 and 4."""


@dataclass
class ImageRecord:
    """One image of the split: where it is, its truth and one model's detections (original
    pixels)."""

    path: Path
    width: int
    height: int
    gt: Shoots
    pred: Detections
    lighting: str | None


@dataclass
class Pairs:
    """The matched shoots of one image at one confidence: ``gt`` (M,) and ``det`` (M,) indices,
    the ground truths left unmatched (``missed``) and the detections (``false``)."""

    gt: np.ndarray
    det: np.ndarray
    missed: np.ndarray
    false: np.ndarray


@dataclass
class ModelRun:
    """One model's pass over the split."""

    name: str
    weights: str
    metrics: dict[str, Any]
    curves: dict[str, dict[str, list[float]]]
    images: list[ImageRecord] = field(default_factory=list)
    params: int | None = None
    gflops: float | None = None
    images_per_s: float | None = None

    @property
    def conf(self) -> float:
        """The operating confidence: the best-F1 confidence of the boxes."""
        return float(self.metrics.get("box_conf", 0.25))

    def pairs(self) -> list[Pairs]:
        """Matched shoots of every image at :attr:`conf` (see the module)."""
        return [match_shoots(record.gt, record.pred, self.conf) for record in self.images]


def match_shoots(gt: Shoots, pred: Detections, conf: float, iou: float = PAIR_IOU) -> Pairs:
    """Class-agnostic greedy matching of the detections at or above ``conf`` to ``gt``."""
    keep = np.flatnonzero(pred.scores >= conf)
    keep = keep[np.argsort(-pred.scores[keep], kind="mergesort")]
    overlap = box_iou(pred.boxes[keep], gt.boxes)
    matches, _ = match_greedy(overlap, np.zeros(len(gt.boxes), bool), np.array([iou]))
    match = matches[0]
    found = match >= 0
    missed = np.ones(len(gt.boxes), bool)
    missed[match[found]] = False
    return Pairs(gt=match[found], det=keep[found], missed=np.flatnonzero(missed),
                 false=keep[~found])


def collect(weights: str | Path, data: str | Path, split: str = "test",
            imgsz: int | None = None, threads: int | None = None, progress: bool = True,
            name: str | None = None) -> ModelRun:
    """Predict ``split`` of ``data`` with ``weights`` (a checkpoint or an exported ``.onnx``)
    as ``yolopc val`` does (NMS across grades, keypoint fusion, conf 0.001) and score it."""
    from yolopc.data.dataset import TeaShootDataset
    from yolopc.inference.predictor import load_backend, set_input_size

    backend = load_backend(weights, "auto", "cpu", threads)
    set_input_size(backend, imgsz, weights)
    dataset = TeaShootDataset(data, split, backend.imgsz)
    run = collect_backend(backend, dataset, name or Path(str(weights)).stem, str(weights),
                          progress)
    if Path(str(weights)).suffix.lower() != ".onnx":  # an exported model has no config
        from yolopc.api import YOLOPC

        info = YOLOPC.load(weights).info(GFLOPS_SIZE)
        run.params, run.gflops = int(info["params"]), float(info["gflops"])
    return run


def collect_backend(backend: Any, dataset: Any, name: str, weights: str = "",
                    progress: bool = True) -> ModelRun:
    """:func:`collect` for a loaded backend (images (B, 3, S, S) -> decoded rows, as
    :func:`~yolopc.engine.evaluate.evaluate_backend` takes it) on a ``TeaShootDataset``."""
    from yolopc.data.dataset import build_dataloader
    from yolopc.engine.evaluate import backend_batches, coco_ground_truth, split_depth_maps

    split = dataset.split
    loader = build_dataloader(dataset, 8, workers=0)
    truth = coco_ground_truth(dataset) or {}
    depth = split_depth_maps(dataset.info, split)
    evaluator = Evaluator(sigmas=dataset.info.eval_oks_sigmas)
    run = ModelRun(name, weights, {}, {})
    started = time.perf_counter()
    for batch, detections in backend_batches(backend, loader, progress=progress):
        for b, dets in enumerate(detections):
            path = Path(batch["paths"][b])
            height, width = (int(v) for v in batch["orig_sizes"][b])
            coco = truth.get(path.name)
            if coco is None:
                raise ValueError(f"{path}: not in the split's COCO file "
                                 f"{dataset.info.coco_path(split)}")
            depth_mm = depth.read(path, (width, height)) if depth is not None else None
            evaluator.update(coco.shoots, dets, image_id=path.name, lighting=coco.lighting,
                             depth_mm=depth_mm,
                             camera=None if depth_mm is None else depth.camera)
            run.images.append(ImageRecord(path, width, height, coco.shoots, dets,
                                          coco.lighting))
    seconds = time.perf_counter() - started
    run.metrics = evaluator.compute()
    run.curves = evaluator.precision_curves()
    run.images_per_s = len(run.images) / seconds if seconds > 0 else None
    return run
