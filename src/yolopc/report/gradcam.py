"""Grad-CAM (Selvaraju et al., 2017) heatmaps of a yolopc network (paper Fig 13).

The map of a layer for a scalar target: each channel of the layer's activations weighted by the
mean over the map of the target's gradient with respect to it, summed, kept where positive,
resized to the image and scaled to 0-1 per image. The report's targets, on one output level:

- ``objectness``: the sum over the level's cells and anchors of sigmoid(objectness), where the
  network finds shoots;
- a keypoint slot: the sum of sigmoid(keypoint confidence) of that slot over the level's
  detections (predictions whose objectness is at least ``DETECTED``, or the ``FALLBACK_TOP``
  most confident when none is), where it finds that keypoint of the shoots it detects.

The layer is the neck's output conv of the level (what the head reads).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from yolopc import schema

OBJECTNESS = "objectness"
DETECTED = 0.25
FALLBACK_TOP = 10


def grad_cam(model: nn.Module, layer: nn.Module, images: torch.Tensor,
             target: Callable[[object], torch.Tensor]) -> np.ndarray:
    """images (B, 3, H, W) -> (B, H, W) float32 heat in 0-1 of ``layer`` for ``target`` (the
    network's output -> one scalar, e.g. a sum over the batch)."""
    saved: dict[str, torch.Tensor] = {}

    def keep(_module: nn.Module, _inputs: object, output: torch.Tensor) -> None:
        saved["activation"] = output
        output.register_hook(lambda grad: saved.__setitem__("gradient", grad))

    handle = layer.register_forward_hook(keep)
    was_training = model.training
    model.eval()
    try:
        with torch.enable_grad():
            model.zero_grad(set_to_none=True)
            target(model(images)).backward()
    finally:
        handle.remove()
        model.zero_grad(set_to_none=True)
        model.train(was_training)
    activation, gradient = saved["activation"].detach(), saved["gradient"].detach()
    weights = gradient.mean(dim=(2, 3), keepdim=True)
    cam = F.relu((weights * activation).sum(dim=1, keepdim=True))
    cam = F.interpolate(cam, size=images.shape[-2:], mode="bilinear", align_corners=False)
    cam = cam[:, 0]
    peak = cam.flatten(1).amax(dim=1)[:, None, None]
    cam = torch.where(peak > 0, cam / torch.where(peak > 0, peak, 1.0), 0.0)
    return cam.float().numpy()  # an image whose map is nowhere positive stays 0


def pose_target(level: int, what: str = OBJECTNESS) -> Callable[[list], torch.Tensor]:
    """The target of one output level of a ``YOLOPose`` (raw (B, A, H, W, 5 + nc + 3K) per
    level): ``objectness`` or a keypoint name (see the module)."""
    if what != OBJECTNESS and what not in schema.KEYPOINT_NAMES:
        raise ValueError(f"Grad-CAM target {what!r}: choose {OBJECTNESS} or a keypoint "
                         f"({', '.join(schema.KEYPOINT_NAMES)})")

    def target(outputs: list) -> torch.Tensor:
        raw = outputs[level]
        objectness = raw[..., 4].sigmoid()
        if what == OBJECTNESS:
            return objectness.sum()
        slot = schema.KEYPOINT_INDEX[what]
        confidence = raw[..., 5 + schema.NUM_CLASSES + 3 * slot + 2].sigmoid().flatten()
        scores = objectness.detach().flatten()
        chosen = scores >= DETECTED
        if not chosen.any():
            chosen[scores.topk(min(FALLBACK_TOP, len(scores))).indices] = True
        return confidence[chosen].sum()

    return target


def overlay(image_bgr: np.ndarray, heat: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The image with ``heat`` (H, W) 0-1 laid over it in the jet colour map."""
    import cv2

    coloured = cv2.applyColorMap(np.uint8(np.clip(heat, 0, 1) * 255), cv2.COLORMAP_JET)
    coloured = cv2.resize(coloured, (image_bgr.shape[1], image_bgr.shape[0]))
    return cv2.addWeighted(image_bgr, 1 - alpha, coloured, alpha, 0)


def cam_grid(runs: list, out, images: int = 3, level: int = 0,
             keypoint: str = "picking_point"):
    """Paper Fig 13: the first ``images`` images of the split, each a row: the letterboxed
    image, then per model (checkpoints only: an exported model has no gradients) its
    objectness heat and its ``keypoint`` heat on output ``level``. Returns (PNG path, the
    models drawn) or (None, []) when no model is a checkpoint."""
    from pathlib import Path

    import cv2

    from yolopc.api import YOLOPC
    from yolopc.data.imageio import read_image
    from yolopc.inference.predictor import letterbox_image
    from yolopc.viz.draw import make_grid

    models = [(run, YOLOPC.load(run.weights)) for run in runs
              if run.weights and Path(run.weights).suffix.lower() != ".onnx"]
    if not models or not runs[0].images:
        return None, []
    tiles = []
    for record in runs[0].images[:images]:
        original = read_image(record.path)
        for column, (run, loaded) in enumerate(models):
            network = loaded.model
            chosen = min(level, len(network.strides) - 1)
            tensor, _, _ = letterbox_image(original, loaded.imgsz)
            batch = torch.from_numpy(tensor)[None]
            shown = cv2.cvtColor(np.uint8(tensor.transpose(1, 2, 0) * 255), cv2.COLOR_RGB2BGR)
            if column == 0:
                tiles.append(shown)
            for what in (OBJECTNESS, keypoint):
                heat = grad_cam(network, network.neck.outputs[chosen], batch,
                                pose_target(chosen, what))[0]
                tile = overlay(shown, heat)
                cv2.putText(tile, f"{run.name}: {what}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX,
                            0.4, (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(tile)
    path = Path(out) / "gradcam.png"
    cv2.imwrite(str(path), make_grid(tiles, cols=1 + 2 * len(models), gap=6))
    return path, [run.name for run, _ in models]
