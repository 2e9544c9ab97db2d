"""Export a :class:`YOLOPose` to ONNX with decoding inside the graph.

The exported graph maps ``images`` (B, 3, H, W) float32 in 0-1 to ``predictions``
(B, N, 5 + C + 3K) float32, one row per anchor and cell (before NMS), laid out as
``x1, y1, x2, y2`` (pixels), ``objectness``, ``C`` class scores, then ``K`` times
``(x px, y px, conf)``; rows in :meth:`PoseCodec.decode`'s order. Everything a runtime needs to
read the output (names, class keypoints, anchors, strides, image size) is stored as string
metadata (``metadata_props``), so :mod:`yolopc.inference.onnx_runtime` needs no torch.

The TorchScript-based exporter (``dynamo=False``) is used: it is the one the DSConv export path
(``torch.onnx.is_in_onnx_export``) is written and tested for.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from yolopc import __version__, schema
from yolopc.models.codec import PoseCodec
from yolopc.models.yolo_pose import YOLOPose

INPUT_NAME = "images"
OUTPUT_NAME = "predictions"
MULTIPLE = 64
"""Image sides must be multiples of the largest stride."""


def output_layout(num_classes: int, num_keypoints: int) -> str:
    """A short human description of a prediction row."""
    return (
        f"predictions (B, N, {5 + num_classes + 3 * num_keypoints}) float32, no NMS: "
        f"x1, y1, x2, y2 (pixels), objectness, {num_classes} class scores (not multiplied by "
        f"objectness), then {num_keypoints} x (x px, y px, conf); scores in 0-1"
    )


class DecodedOutput(nn.Module):
    """Wraps a YOLOPose: images (B, 3, H, W) float 0-1 -> predictions (B, N, 5 + C + 3K) float32.

    Per prediction: xyxy box pixels (4), objectness (1), class scores (C), then K x (x px, y px,
    conf), i.e. the concatenation of :meth:`PoseCodec.decode`'s boxes, objectness, class scores
    and flattened keypoints, computed by :meth:`PoseCodec.decode_rows`. The anchors are read
    from the model's buffer at every call; decoding runs in float32 whatever the network's dtype.
    """

    def __init__(self, model: YOLOPose) -> None:
        super().__init__()
        self.model = model
        self.strides = tuple(float(s) for s in model.strides.tolist())  # fixed, e.g. (8, 16, 32)
        self.num_classes = model.config.num_classes
        self.num_keypoints = model.config.num_keypoints

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, 3, H, W) in 0-1, H and W multiples of 64 -> (B, N, 5 + C + 3K)."""
        codec = PoseCodec(self.strides, self.model.anchors, self.num_classes, self.num_keypoints)
        maps = self.model(images, channels_first=True)  # (B, A, NO, H, W) per level
        maps = [m if m.dtype == torch.float32 else m.float() for m in maps]
        return codec.decode_rows(maps)  # pixels in float32 whatever the network's dtype


def onnx_metadata(model: YOLOPose, imgsz: int, dynamic: bool, batch: int = 1) -> dict[str, str]:
    """The strings stored as ONNX ``metadata_props`` (lists and dicts as JSON)."""
    config = model.config
    return {
        "yolopc_version": __version__,
        "class_names": json.dumps(list(schema.CLASS_NAMES)),
        "keypoint_names": json.dumps(list(schema.KEYPOINT_NAMES)),
        "class_keypoints": json.dumps({k: list(v) for k, v in schema.CLASS_KEYPOINTS.items()}),
        "anchors": json.dumps(model.anchors.detach().cpu().tolist()),
        "strides": json.dumps([int(s) for s in model.strides.tolist()]),
        "imgsz": str(int(imgsz)),
        "dynamic": json.dumps(bool(dynamic)),
        "batch": str(int(batch)),
        "output_layout": output_layout(config.num_classes, config.num_keypoints),
        "preset": config.name,
        "precision": "fp32",
        "model_config": json.dumps(config.to_dict()),
    }


OPSETS = (11, 20)
"""The ONNX opsets the export supports: the model's ops need 11; 20 is the newest the
TorchScript-based exporter writes."""
REFINER_OPSET = 16
"""The oldest opset with GridSample, which the keypoint refiner (``kpt_refine``) needs."""


def export_onnx(
    model: YOLOPose,
    path: str | Path,
    imgsz: int = 640,
    dynamic: bool = False,
    opset: int = 17,
    batch: int = 1,
) -> Path:
    """Export a fused copy of ``model`` (eval mode) to ``path``, written atomically.

    Args:
        model: the network; it is not modified.
        path: the ``.onnx`` file to write (parent folders are created).
        imgsz: square input side in pixels, a multiple of 64; the fixed size of a static model
            and the trace size of a dynamic one.
        dynamic: make batch, height and width dynamic axes.
        opset: ONNX opset version.
        batch: batch size of the trace (the fixed batch of a static model).

    Returns:
        ``path`` as a Path, after ``onnx.checker`` has accepted the file.
    """
    import onnx  # optional dependency: only the exporter needs it

    if imgsz <= 0 or imgsz % MULTIPLE:
        raise ValueError(f"imgsz must be a positive multiple of {MULTIPLE}, got {imgsz}")
    if batch < 1:
        raise ValueError(f"batch must be at least 1, got {batch}")
    if not OPSETS[0] <= opset <= OPSETS[1]:
        raise ValueError(f"opset {opset}: the export needs an ONNX opset from {OPSETS[0]} "
                         f"(cumsum) to {OPSETS[1]} (the TorchScript exporter's newest)")
    if model.config.kpt_refine and opset < REFINER_OPSET:
        raise ValueError(f"opset {opset}: the keypoint refiner (kpt_refine) samples with "
                         f"GridSample, which needs opset {REFINER_OPSET} or newer")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = DecodedOutput(copy.deepcopy(model).cpu().float().eval().fuse()).eval()
    images = torch.rand(batch, 3, imgsz, imgsz, generator=torch.Generator().manual_seed(0))
    dynamic_axes = (
        {INPUT_NAME: {0: "batch", 2: "height", 3: "width"}, OUTPUT_NAME: {0: "batch", 1: "n"}}
        if dynamic else None
    )
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape checks, not taken
            warnings.filterwarnings("ignore", "Constant folding - Only steps=1")  # ReOrg slices
            torch.onnx.export(
                wrapper, (images,), str(tmp), opset_version=opset, dynamo=False,
                input_names=[INPUT_NAME], output_names=[OUTPUT_NAME], dynamic_axes=dynamic_axes,
                do_constant_folding=True, training=torch.onnx.TrainingMode.EVAL,
            )
        proto = onnx.load(str(tmp))
        for key, value in onnx_metadata(model, imgsz, dynamic, batch).items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, value
        proto.producer_name = "yolopc"
        proto.producer_version = __version__
        onnx.checker.check_model(proto)
        onnx.save(proto, str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
