"""Evaluation on a split: inference, post-processing, metrics (docs/design.md section 4).

Predictions are mapped back to the original image pixels and scored against the split's COCO
file (``annotations/{split}.json``: the same ground truth pycocotools reads, with lighting and
occlusion attributes); where a dataset has no COCO file, against its YOLO labels. With
:class:`DepthMaps` each image's depth map and the camera also go to the evaluator, for the
picking point's error in millimetres (``depth/{split}/`` and ``camera.json`` of a converted
dataset, :func:`split_depth_maps`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from yolopc import schema
from yolopc.data.convert import CAMERA_FILE
from yolopc.data.depth_maps import DepthMaps, read_camera
from yolopc.data.formats import DatasetInfo, Shoots
from yolopc.data.transforms import letterbox_to_original
from yolopc.detections import Detections
from yolopc.engine.train import autocast_for
from yolopc.inference.postprocess import FUSE_KEYPOINTS, postprocess_image, scale_to_original
from yolopc.metrics.breakdown import Evaluator
from yolopc.metrics.coco_files import load_coco_ground_truth
from yolopc.models.codec import PoseCodec
from yolopc.progress import progress_bar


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


def split_depth_maps(info: DatasetInfo | None, split: str, depth: str | Path | None = None,
                     camera: str | Path | None = None) -> DepthMaps | None:
    """The depth maps of a dataset's split: ``depth/{split}/`` of the dataset (or the folder
    ``depth``) with ``camera.json`` of the dataset (or the file ``camera``).

    None when the dataset has no such folder or no camera file and neither was given; a folder
    or camera that was given but is missing, or lacks its counterpart, is an error. Without a
    dataset (``info`` None) both ``depth`` and ``camera`` must be given.
    """
    if info is None and (depth is None or camera is None):
        raise ValueError("without a dataset (--data), --depth DIR and --camera FILE go together")
    folder = Path(depth) if depth is not None else info.root / "depth" / split
    camera_path = Path(camera) if camera is not None else info.root / CAMERA_FILE
    if not folder.is_dir():
        if depth is None and camera is None:
            return None
        raise FileNotFoundError(f"{folder}: no such folder of depth maps (give --depth DIR)")
    if not camera_path.is_file():
        if depth is None and camera is None:
            return None
        raise FileNotFoundError(f"{camera_path}: no camera intrinsics for the depth maps in "
                                f"{folder} (give --camera FILE)")
    return DepthMaps(folder, read_camera(camera_path))


def _detect(loader: torch.utils.data.DataLoader, forward: Callable[[torch.Tensor], np.ndarray],
            conf: float, iou: float, max_det: int, progress: bool, agnostic: bool = True,
            fuse_keypoints: float = FUSE_KEYPOINTS) -> Iterator[tuple[dict, list[Detections]]]:
    """``(batch, detections in original pixels per image)`` per batch.

    ``forward`` maps the loader's images (B, 3, S, S) to decoded rows (B, N, 5 + C + 3K), the
    layout of :class:`~yolopc.export.onnx.DecodedOutput`; the rows then go through the
    post-processing that ``yolopc predict`` runs (:func:`postprocess_image` and
    :func:`scale_to_original`, boxes clipped to the image)."""
    for batch in progress_bar(loader, desc="evaluating", unit="batch", enabled=progress,
                              dynamic_ncols=True):
        rows = forward(batch["images"])
        detections = []
        for b, ratio_pad in enumerate(batch["ratio_pads"]):
            height, width = batch["orig_sizes"][b]
            shoots = postprocess_image(rows[b], conf, iou, max_det, agnostic=agnostic,
                                       fuse_keypoints=fuse_keypoints)
            detections.append(scale_to_original(shoots, ratio_pad.ratio, ratio_pad.pad,
                                                width, height))
        yield batch, detections


def decoded_rows(decoded: dict[str, torch.Tensor]) -> torch.Tensor:
    """:meth:`PoseCodec.decode`'s dict -> its rows (B, N, 5 + C + 3K): boxes, objectness,
    class scores and the flattened keypoints, concatenated."""
    return torch.cat((decoded["boxes"], decoded["objectness"].unsqueeze(-1),
                      decoded["class_scores"], decoded["keypoints"].flatten(-2)), dim=-1)


@torch.no_grad()
def predict_batches(model: nn.Module, loader: torch.utils.data.DataLoader,
                    device: torch.device, conf: float = 0.001, iou: float = 0.65,
                    max_det: int = 300, bf16: bool = False, progress: bool = True,
                    agnostic: bool = True, fuse_keypoints: float = FUSE_KEYPOINTS
                    ) -> Iterator[tuple[dict, list[Detections]]]:
    """Yield ``(batch, detections in original pixels per image)`` for every batch; NMS across
    grades unless ``agnostic`` is False, keypoints fused above ``fuse_keypoints`` IoU when it
    is above 0 (see :func:`~yolopc.inference.postprocess.postprocess_image`)."""
    model.eval()
    codec = PoseCodec(model.strides.tolist(), model.anchors)

    def forward(images: torch.Tensor) -> np.ndarray:
        with autocast_for(device, bf16, amp=True):
            raw = model(images.to(device))
        return decoded_rows(codec.decode([r.float() for r in raw])).float().cpu().numpy()

    yield from _detect(loader, forward, conf, iou, max_det, progress, agnostic, fuse_keypoints)


def backend_batches(backend: Callable[[np.ndarray], np.ndarray],
                    loader: torch.utils.data.DataLoader, conf: float = 0.001,
                    iou: float = 0.65, max_det: int = 300, progress: bool = True,
                    agnostic: bool = True, fuse_keypoints: float = FUSE_KEYPOINTS
                    ) -> Iterator[tuple[dict, list[Detections]]]:
    """:func:`predict_batches` for a deployment backend (see :func:`evaluate_backend`)."""
    num_classes = int(getattr(backend, "num_classes", schema.NUM_CLASSES))
    expected = 5 + num_classes + 3 * schema.NUM_KEYPOINTS

    def forward(images: torch.Tensor) -> np.ndarray:
        rows = np.asarray(backend(images.numpy()), dtype=np.float32)
        if rows.ndim != 3 or rows.shape[-1] != expected:
            raise ValueError(f"the backend gave rows of shape {rows.shape}; expected (B, N, "
                             f"{expected}): 5 + {num_classes} classes + 3 x "
                             f"{schema.NUM_KEYPOINTS} keypoints")
        return rows

    yield from _detect(loader, forward, conf, iou, max_det, progress, agnostic, fuse_keypoints)


def _score(batches, ground_truth: dict[str, Any] | None, sigmas: Sequence[float],
           max_det: int, depth: DepthMaps | None = None) -> dict[str, Any]:
    evaluator = Evaluator(sigmas=sigmas, max_detections=max_det)
    for batch, detections in batches:
        for b, dets in enumerate(detections):
            path = Path(batch["paths"][b])
            coco = ground_truth.get(path.name) if ground_truth is not None else None
            gt = coco.shoots if coco is not None else _loader_ground_truth(batch, b)
            lighting = coco.lighting if coco is not None else None
            height, width = batch["orig_sizes"][b]
            depth_mm = depth.read(path, (width, height)) if depth is not None else None
            evaluator.update(gt, dets, image_id=path.name, lighting=lighting,
                             depth_mm=depth_mm, camera=None if depth_mm is None else depth.camera)
    return evaluator.compute()


def evaluate(model: nn.Module, loader: torch.utils.data.DataLoader, device: torch.device,
             conf: float = 0.001, iou: float = 0.65, max_det: int = 300,
             sigmas: Sequence[float] = schema.DEFAULT_EVAL_OKS_SIGMAS, bf16: bool = False,
             progress: bool = True, depth: DepthMaps | None = None, agnostic: bool = True,
             fuse_keypoints: float = FUSE_KEYPOINTS) -> dict[str, Any]:
    """Box and pose metrics of ``model`` on the loader's split (a validation loader: no
    augmentation, so that every sample carries its ``ratio_pad``); with ``depth``, also the
    picking point's 3D error of the images that have a depth map. ``agnostic`` and
    ``fuse_keypoints``: the post-processing, as :func:`predict_batches` takes them."""
    batches = predict_batches(model, loader, device, conf, iou, max_det, bf16, progress,
                              agnostic, fuse_keypoints)
    return _score(batches, coco_ground_truth(loader.dataset), sigmas, max_det, depth)


def evaluate_backend(backend: Callable[[np.ndarray], np.ndarray],
                     loader: torch.utils.data.DataLoader, conf: float = 0.001,
                     iou: float = 0.65, max_det: int = 300,
                     sigmas: Sequence[float] = schema.DEFAULT_EVAL_OKS_SIGMAS,
                     progress: bool = True, depth: DepthMaps | None = None,
                     agnostic: bool = True,
                     fuse_keypoints: float = FUSE_KEYPOINTS) -> dict[str, Any]:
    """The metrics of :func:`evaluate` for a deployment backend: an exported ONNX model
    (:class:`~yolopc.inference.onnx_runtime.OnnxPoseModel`, float or int8) or a
    :class:`~yolopc.inference.predictor.TorchBackend` in any dtype.

    backend: images (B, 3, S, S) float32 0-1 numpy -> (B, N, 5 + C + 3K) decoded rows; its
    ``num_classes`` attribute (default: the schema's) splits the rows.
    """
    batches = backend_batches(backend, loader, conf, iou, max_det, progress, agnostic,
                              fuse_keypoints)
    return _score(batches, coco_ground_truth(loader.dataset), sigmas, max_det, depth)


def evaluate_deployed(weights: str | Path, data: str | Path, split: str = "val",
                      imgsz: int | None = None, batch: int = 16, device: str = "cpu",
                      workers: int = 0, conf: float = 0.001, iou: float = 0.65,
                      max_det: int = 300, threads: int | None = None, dtype: str = "fp32",
                      progress: bool = True, depth: str | Path | None = None,
                      camera: str | Path | None = None, agnostic: bool = True,
                      fuse_keypoints: float = FUSE_KEYPOINTS, tta: bool = False) -> dict[str, Any]:
    """The metrics of a model as deployment runs it: an exported ``.onnx`` (float or int8)
    through ONNX Runtime, or a checkpoint through the fused torch backend in ``dtype``.

    imgsz: the input size; a static ONNX model runs only at its own (None: the model's).
    depth, camera: the folder of depth maps and the camera file (default: the dataset's
    ``depth/{split}/`` and ``camera.json``, see :func:`split_depth_maps`). agnostic,
    fuse_keypoints: the post-processing (:func:`predict_batches`); tta: also predict on the
    mirrored images (:class:`~yolopc.inference.tta.FlipAugmented`).
    """
    from yolopc.data.dataset import TeaShootDataset, build_dataloader
    from yolopc.inference.predictor import load_backend, set_input_size
    from yolopc.inference.tta import FlipAugmented

    backend = load_backend(weights, "auto", device, threads, dtype)
    set_input_size(backend, imgsz, weights)
    if tta:
        backend = FlipAugmented(backend)
    dataset = TeaShootDataset(data, split, backend.imgsz)
    loader = build_dataloader(dataset, batch, workers=workers)
    return evaluate_backend(backend, loader, conf, iou, max_det,
                            dataset.info.eval_oks_sigmas, progress,
                            split_depth_maps(dataset.info, split, depth, camera),
                            agnostic, fuse_keypoints)
