"""The keypoint head of YOLOv7-pose (``IKeypoint``), with one clean output layout.

Per level, boxes / objectness / classes come from a 1x1 conv wrapped in YOLOR's implicit
layers (``ImplicitAdd`` before, ``ImplicitMul`` after), and keypoints from a tower of
depthwise 3x3 + pointwise 1x1 convs. Each level returns a raw tensor
``(B, A, H, W, 4 + 1 + nc + 3K)`` laid out per anchor as
``(tx, ty, tw, th, obj, cls_0 .. cls_nc-1, kx_0, ky_0, kc_0, ..., kx_K-1, ky_K-1, kc_K-1)``;
``models.codec`` turns it into pixels.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from yolopc.models.common import Conv, DWConv, ImplicitAdd, ImplicitMul

TOWER_KINDS = ("depthwise", "dense")


def keypoint_tower(channels: int, out_channels: int, depth: int = 6,
                   kind: str = "depthwise") -> nn.Sequential:
    """The keypoint branch of one level: ``(B, channels, H, W) -> (B, out_channels, H, W)``.

    ``depthwise`` (YOLOv7-pose): ``depth`` depthwise 3x3 convs, pointwise 1x1 convs between
    them, and a final 1x1 conv. ``dense`` (as YOLOv8-pose's keypoint branch): ``depth`` full
    3x3 convs at ``max(channels // 4, out_channels)`` channels, then a final 1x1 conv.
    """
    if kind not in TOWER_KINDS:
        raise ValueError(f"keypoint tower {kind!r}: choose one of {TOWER_KINDS}")
    layers: list[nn.Module] = []
    if kind == "dense":
        width = max(channels // 4, out_channels)
        for i in range(depth):
            layers.append(Conv(channels if i == 0 else width, width, 3))
        layers.append(nn.Conv2d(width if depth else channels, out_channels, 1))
        return nn.Sequential(*layers)
    for i in range(depth):
        layers.append(DWConv(channels, channels, 3))
        if i < depth - 1:
            layers.append(Conv(channels, channels, 1))
    layers.append(nn.Conv2d(channels, out_channels, 1))
    return nn.Sequential(*layers)


class KeypointHead(nn.Module):
    """``[(B, ch_l, H_l, W_l)] -> [(B, A, H_l, W_l, 5 + nc + 3K)]`` for each level l.

    Args:
        channels: input channels per level.
        num_anchors: anchors per level (3).
        num_classes, num_keypoints: 2 and 6 for tea shoots.
        strides: stride of each level in pixels, used only to initialise the biases.
        tower_depth: 3x3 convs in each keypoint tower (6 in YOLOv7-pose).
        tower: the kind of keypoint tower, ``depthwise`` (YOLOv7-pose) or ``dense``
            (:func:`keypoint_tower`).
        detail: channels of the finer features that the first level's keypoint tower sees
            beside that level's own (``forward``'s ``detail``); 0: none.
    """

    def __init__(self, channels: tuple[int, ...], num_anchors: int = 3, num_classes: int = 2,
                 num_keypoints: int = 6, strides: tuple[float, ...] = (8, 16, 32, 64),
                 tower_depth: int = 6, tower: str = "depthwise", detail: int = 0) -> None:
        super().__init__()
        self.num_anchors = num_anchors
        self.num_classes = num_classes
        self.num_keypoints = num_keypoints
        self.det_outputs = 5 + num_classes
        self.kpt_outputs = 3 * num_keypoints
        self.det = nn.ModuleList(nn.Conv2d(c, self.det_outputs * num_anchors, 1)
                                 for c in channels)
        self.implicit_add = nn.ModuleList(ImplicitAdd(c) for c in channels)
        self.implicit_mul = nn.ModuleList(ImplicitMul(self.det_outputs * num_anchors)
                                          for _ in channels)
        self.kpt = nn.ModuleList(
            keypoint_tower(c + (detail if i == 0 else 0), self.kpt_outputs * num_anchors,
                           tower_depth, tower) for i, c in enumerate(channels))
        self._init_biases(strides)

    @property
    def outputs_per_anchor(self) -> int:
        return self.det_outputs + self.kpt_outputs

    def _init_biases(self, strides: tuple[float, ...]) -> None:
        """YOLOv5's prior: about 8 objects per 640 image, classes equally likely."""
        for conv, stride in zip(self.det, strides):
            bias = conv.bias.data.view(self.num_anchors, -1)
            bias[:, 4] += math.log(8 / (640 / stride) ** 2)
            bias[:, 5:] += math.log(0.6 / (self.num_classes - 0.99))

    def forward(self, features: list[torch.Tensor], channels_first: bool = False,
                detail: torch.Tensor | None = None) -> list[torch.Tensor]:
        """features: (B, ch_l, H_l, W_l) per level -> (B, A, H_l, W_l, NO) per level, or with
        ``channels_first`` (B, A, NO, H_l, W_l): the same numbers before the permute, which the
        ONNX export decodes without a transpose per level. detail: (B, detail, H_0, W_0), the
        first level's extra keypoint features (when the head was built with ``detail``)."""
        outputs = []
        for i, x in enumerate(features):
            b, _, h, w = x.shape
            det = self.implicit_mul[i](self.det[i](self.implicit_add[i](x)))
            kpt = self.kpt[i](x if i or detail is None else torch.cat((x, detail), 1))
            det = det.view(b, self.num_anchors, self.det_outputs, h, w)
            kpt = kpt.view(b, self.num_anchors, self.kpt_outputs, h, w)
            maps = torch.cat((det, kpt), 2)
            outputs.append(maps if channels_first else maps.permute(0, 1, 3, 4, 2).contiguous())
        return outputs

    def fuse(self) -> None:
        """Fold the implicit layers into the 1x1 detection convs (inference only)."""
        for i, conv in enumerate(self.det):
            if isinstance(self.implicit_add[i], nn.Identity):
                continue
            weight = conv.weight.data.flatten(1)
            conv.bias.data += weight @ self.implicit_add[i].implicit.data.flatten()
            scale = self.implicit_mul[i].implicit.data.flatten()
            conv.bias.data *= scale
            conv.weight.data *= scale.view(-1, 1, 1, 1)
            self.implicit_add[i] = nn.Identity()
            self.implicit_mul[i] = nn.Identity()
