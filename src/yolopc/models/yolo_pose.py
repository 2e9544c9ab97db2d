"""The YOLOv7-w6-pose network and the YOLO-PC variants, built from a small config.

Topology (yolov7-w6-pose): a ReOrg stem, five stride-2 stages each ending in an ELAN block
(strides 4 to 64), SPPCSPC on the deepest stage, a PAN neck of ELAN-W blocks (top-down, then
bottom-up), a 3x3 conv per level, and the keypoint head on four levels (strides 8, 16, 32, 64)
with three anchors each.

The paper's changes are switches on :class:`ModelConfig`:

- ``ghost``: GhostConv replaces the plain 3x3 convs (the ELAN chains and the stride-2 convs of
  the backbone and neck, the 3x3 convs of SPPCSPC and the per-level output convs) and the
  1x1 convs of the neck, "most CBS modules" as the paper says. The backbone's 1x1 convs, the
  stem and the head stay plain. This is the placement that reproduces Table 3: ghosting only
  3x3 convs leaves too many parameters, ghosting every 1x1 conv too as well takes too many.
- ``ela``: ELA-SPPCSPC (attention inside SPPCSPC and after its last conv). ELA's 1-D conv
  is grouped in ``ela_groups`` groups: Table 3 charges ELA with 1.05 M parameters, which a
  depthwise 1-D conv (a few thousand) cannot account for.
- ``dsconv``: 3x3 convs of the backbone's ELAN chains become dynamic snake convolutions
  (three branches fused by a 1x1 conv), as ``dsconv_chain`` lists them: (stage, n) turns the
  first n chain convs of a stage into DSConv. Table 3 charges DSConv with 14.6 M parameters
  and 54.7 GFLOPs, about 1,900 output pixels per added parameter at 640: between the
  stride-8 (80 x 80) and stride-32 (20 x 20) stages. The whole chains of the stride-8 and
  stride-16 stages plus half the stride-32 chain meet both numbers (within 2%); no single
  stage does (the stride-16 chain alone gives half the parameters, the stride-32 chain alone
  the parameters at a quarter of the FLOPs).
- ``box_loss``: ``ciou`` or ``eiou``, read by the loss, not by the network.

Sizes: ``width`` and ``depth`` multipliers scale channels (rounded to multiples of
``channel_multiple``, 8) and the ELAN chain length; the presets table gives the paper's full
size and ``-m``, ``-s``, ``-n``. The full, ``-m`` and ``-s`` sizes keep the paper's topology.
The nano is ours to design (``NANO_TOPOLOGY``): three levels (strides 8 to 32: at 320-640 px a
tea shoot never reaches the stride-64 level), keypoint towers of four depthwise convs instead
of six, one DSConv (the first conv of the stride-16 chain), a stem of one strided 3x3 conv
instead of ReOrg + conv (``stem="conv"``), 3 x 3 cheap kernels in its GhostConvs instead of
5 x 5 (``ghost_kernel``), and the stride-4 stage, folded to stride 8, read by the finest
level's keypoint towers beside that level's features (``kpt_detail=32``: keypoints from finer
detail than the stride-8 boxes need; docs/keypoints.md, R34), and a keypoint refiner that
moves the keypoints of each image's 500 most likely candidates by what the stride-4 features
show where the head put them (``kpt_refine=32``, ``kpt_refine_top=500``; R36 and R38). It
keeps every module of the paper: GhostConv, DSConv, ELA-SPPCSPC and, for ``yolo-pc-n``, EIoU.
``stem_channels`` narrows the stem and the stride-4 stage and ``backbone_chain_depths`` sets
the ELAN chain of each backbone stage (neither is used by a preset). How each choice was
measured: docs/learning.md and docs/keypoints.md.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
from torch import nn

from yolopc import schema
from yolopc.models.common import Conv, ReOrg, fuse_modules
from yolopc.models.dsconv import DSConv
from yolopc.models.ela import ELA
from yolopc.models.elan import ELAN, ConvFactory
from yolopc.models.ghost import conv_factory
from yolopc.models.head import KeypointHead
from yolopc.models.refine import KeypointRefiner
from yolopc.models.sppcspc import SPPCSPC

STRIDES: tuple[int, ...] = (8, 16, 32, 64)

DEFAULT_ANCHORS: tuple[tuple[float, ...], ...] = (
    (19, 27, 44, 40, 38, 94),
    (96, 68, 86, 152, 180, 137),
    (140, 301, 303, 264, 238, 542),
    (436, 615, 739, 380, 925, 792),
)
"""yolov7-w6-pose anchors (w, h pixels) per level; re-fitted to the data at training time."""

BACKBONE_WIDTHS: tuple[int, ...] = (64, 128, 256, 512, 768, 1024)
"""Stem, then the output of each stride-2 stage (strides 4, 8, 16, 32, 64) at full size."""

NECK_WIDTHS: tuple[int, ...] = (128, 256, 384, 512)
"""Neck channels per output level (strides 8, 16, 32, 64); the head sees twice these."""



@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a network; saved in every checkpoint."""

    name: str = "yolov7-w6-pose"
    width: float = 1.0
    depth: float = 1.0
    ghost: bool = False
    ela: bool = False
    dsconv: bool = False
    box_loss: str = "ciou"
    num_classes: int = schema.NUM_CLASSES
    num_keypoints: int = schema.NUM_KEYPOINTS
    anchors: tuple[tuple[float, ...], ...] = DEFAULT_ANCHORS
    ela_kernel: int = 7
    ela_groups: int = 4
    dsconv_chain: tuple[tuple[int, int], ...] = ((1, 4), (2, 4), (3, 2))
    tower_depth: int = 6
    kpt_tower: str = "depthwise"
    """The keypoint branch: ``depthwise`` (YOLOv7-pose's tower) or ``dense`` (full 3x3 convs,
    as YOLOv8-pose; :func:`~yolopc.models.head.keypoint_tower`)."""
    kpt_detail: int = 0
    """Channels of stride-4 detail that the finest level's keypoint towers also see (the
    stride-4 stage folded to stride 8 by space-to-depth and a 1x1 conv); 0: none, as the
    paper."""
    kpt_detail_detach: bool = False
    """The detail reads the stride-4 stage without passing its gradient back: the keypoint
    loss then trains the detail's conv but not the backbone through it."""
    kpt_refine: int = 0
    """Channels of the keypoint refiner (:class:`~yolopc.models.refine.KeypointRefiner`):
    every candidate's keypoints shifted by an MLP from stride-4 features sampled where the
    head put them, at every level; 0: none, as the paper and its presets (the nano has 32:
    R36 and R38 in docs/keypoints.md)."""
    kpt_refine_patch: int = 1
    """Points the refiner samples per keypoint: a ``kpt_refine_patch`` x ``kpt_refine_patch``
    grid around it, one stride-4 cell apart (1: the keypoint alone)."""
    kpt_refine_top: int = 0
    """Candidates the refiner shifts per image, those of highest objectness over all levels;
    the others keep the head's keypoints (0: every candidate)."""
    num_levels: int = 4
    stem: str = "reorg"
    channel_multiple: int = 8
    ghost_kernel: int = 5
    stem_channels: tuple[int, ...] = ()
    """Output channels of the stem and the stride-4 stage, as they are (not scaled by
    ``width``; one value sets the stem's alone); empty: ``BACKBONE_WIDTHS`` scaled like every
    other stage."""
    backbone_chain_depths: tuple[int, ...] = ()
    """Convs in the ELAN chain of each backbone stage, stride 4 first, as they are (not scaled
    by ``depth``); 0 leaves a stage its stride-2 conv alone; fewer values than stages set the
    first ones; empty: every stage ``scale_depth(4, depth)`` like the neck."""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["anchors"] = [list(a) for a in self.anchors]
        data["dsconv_chain"] = [list(pair) for pair in self.dsconv_chain]
        for name in _INT_TUPLES:
            data[name] = list(getattr(self, name))
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {sorted(unknown)}")
        values = dict(data)
        if "anchors" in values:
            values["anchors"] = tuple(tuple(float(v) for v in a) for a in values["anchors"])
        if "dsconv_chain" in values:
            values["dsconv_chain"] = tuple(tuple(pair) for pair in values["dsconv_chain"])
        for name in _INT_TUPLES:
            if name in values:
                values[name] = tuple(int(v) for v in values[name])
        return cls(**values)


_INT_TUPLES = ("stem_channels", "backbone_chain_depths")
"""``ModelConfig`` fields that are flat tuples of ints (saved as lists)."""


def _variant(name: str, ghost: bool, ela: bool, dsconv: bool, box_loss: str) -> ModelConfig:
    return ModelConfig(name=name, ghost=ghost, ela=ela, dsconv=dsconv, box_loss=box_loss)


_PAPER_PRESETS: dict[str, ModelConfig] = {
    "yolov7-w6-pose": _variant("yolov7-w6-pose", False, False, False, "ciou"),
    "ghost": _variant("ghost", True, False, False, "ciou"),
    "ghost-ela": _variant("ghost-ela", True, True, False, "ciou"),
    "ghost-ela-dsconv": _variant("ghost-ela-dsconv", True, True, True, "ciou"),
    "yolo-pc": _variant("yolo-pc", True, True, True, "eiou"),
}

NANO_TOPOLOGY: dict[str, Any] = {"num_levels": 3, "tower_depth": 4, "dsconv_chain": ((2, 2),),
                                 "stem": "conv", "ghost_kernel": 3, "kpt_detail": 32,
                                 "kpt_refine": 32, "kpt_refine_top": 500}
"""What the nano scale changes besides width and depth (see the module docstring)."""

SCALES: dict[str, dict[str, Any]] = {
    "": {"width": 1.0, "depth": 1.0},
    "-m": {"width": 0.75, "depth": 0.75},
    "-s": {"width": 0.5, "depth": 0.5},
    "-n": {"width": 0.3125, "depth": 0.5, **NANO_TOPOLOGY},
}
"""Suffix -> the ModelConfig fields of that scale: width and depth multipliers, and for the
nano its own topology."""


def preset_names() -> list[str]:
    """Every preset: the paper's five rows of Table 3 at every scale."""
    return [base + suffix for suffix in SCALES for base in _PAPER_PRESETS]


def preset(name: str) -> ModelConfig:
    """The config of a named preset, e.g. ``yolo-pc-n`` or ``yolov7-w6-pose``."""
    for suffix, fields in SCALES.items():
        base = name[: len(name) - len(suffix)] if suffix else name
        if suffix and not name.endswith(suffix):
            continue
        if base in _PAPER_PRESETS:
            return replace(_PAPER_PRESETS[base], name=name, **fields)
    raise ValueError(f"unknown model preset {name!r}; choose one of: {', '.join(preset_names())}")


def scale_width(channels: int, width: float, multiple: int = 8) -> int:
    """Channels times the width multiplier, rounded up to a multiple of ``multiple``."""
    return max(multiple, int(math.ceil(channels * width / multiple) * multiple))


def scale_depth(n: int, depth: float) -> int:
    return max(1, round(n * depth))


class Backbone(nn.Module):
    """``(B, 3, H, W) -> [P3, P4, P5, P6]`` features at strides 8, 16, 32, 64.

    ``chain_convs``: per stage, the factory of each conv of its ELAN chain (their number is the
    chain's length; none: the stage is its stride-2 conv alone)."""

    def __init__(self, widths: tuple[int, ...], conv: ConvFactory,
                 chain_convs: tuple[tuple[ConvFactory, ...], ...], stem: str = "reorg") -> None:
        super().__init__()
        if stem == "reorg":  # space to depth, then a 3x3 conv at half resolution
            self.stem = nn.Sequential(ReOrg(), Conv(12, widths[0], 3, 1))
        elif stem == "conv":  # one strided 3x3 conv, a quarter of the FLOPs
            self.stem = nn.Sequential(Conv(3, widths[0], 3, 2))
        else:
            raise ValueError(f"stem {stem!r}: choose 'reorg' or 'conv'")
        self.stages = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:])):
            blocks = [conv(c_in, c_out, 3, 2)]
            if chain_convs[i]:
                blocks.append(ELAN(c_out, c_out, c_out // 2, c_out // 2, len(chain_convs[i]),
                                   keep_all=False, conv=Conv, chain_convs=chain_convs[i]))
            self.stages.append(nn.Sequential(*blocks))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Every stage's output, strides 4 to 64 (the neck takes them from stride 8 on)."""
        x = self.stem(x)
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


class Neck(nn.Module):
    """SPPCSPC + PAN of ELAN-W blocks: backbone ``[P3..P6]`` -> head inputs ``[P3..P6]``."""

    def __init__(self, backbone_widths: tuple[int, ...], widths: tuple[int, ...],
                 chain_depth: int, conv: ConvFactory,
                 attention: type[nn.Module] | None) -> None:
        super().__init__()
        top = len(widths) - 1
        self.spp = SPPCSPC(backbone_widths[top], widths[top], conv=conv, attention=attention)
        self.reduce = nn.ModuleList(conv(widths[i + 1], widths[i], 1, 1) for i in range(top))
        self.lateral = nn.ModuleList(conv(backbone_widths[i], widths[i], 1, 1)
                                     for i in range(top))
        self.top_down = nn.ModuleList(
            ELAN(2 * widths[i], widths[i], widths[i], widths[i] // 2, chain_depth,
                 keep_all=True, conv=conv) for i in range(top))
        self.down = nn.ModuleList(conv(widths[i - 1], widths[i], 3, 2)
                                  for i in range(1, top + 1))
        self.bottom_up = nn.ModuleList(
            ELAN(2 * widths[i], widths[i], widths[i], widths[i] // 2, chain_depth,
                 keep_all=True, conv=conv) for i in range(1, top + 1))
        self.outputs = nn.ModuleList(conv(c, 2 * c, 3, 1) for c in widths)
        self.upsample = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        top = len(features) - 1
        inner = [torch.empty(0)] * top + [self.spp(features[top])]
        for i in range(top - 1, -1, -1):
            up = self.upsample(self.reduce[i](inner[i + 1]))
            inner[i] = self.top_down[i](torch.cat((self.lateral[i](features[i]), up), 1))
        outs = [inner[0]]
        for i in range(1, top + 1):
            down = self.down[i - 1](outs[i - 1])
            outs.append(self.bottom_up[i - 1](torch.cat((down, inner[i]), 1)))
        return [conv(x) for conv, x in zip(self.outputs, outs)]


class YOLOPose(nn.Module):
    """The whole network: ``(B, 3, H, W)`` images in 0-1 -> raw head outputs per level.

    ``forward`` returns a list of ``(B, 3, H / s, W / s, 5 + nc + 3K)`` tensors for the
    strides ``s`` in ``self.strides``; ``models.codec.PoseCodec`` decodes them with
    ``self.anchors`` ((L, 3, 2) pixels). H and W must be multiples of 64.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        width, levels = config.width, config.num_levels
        if not 1 <= levels <= len(STRIDES):
            raise ValueError(f"num_levels {levels}: must be 1 to {len(STRIDES)}")
        strides = STRIDES[:levels]
        multiple = config.channel_multiple
        backbone_widths = tuple(scale_width(c, width, multiple)
                                for c in BACKBONE_WIDTHS[:levels + 2])
        if config.stem_channels:
            if len(config.stem_channels) > 2 or min(config.stem_channels) < 1:
                raise ValueError(f"stem_channels {list(config.stem_channels)}: give the "
                                 "channels of the stem and of the stride-4 stage, e.g. [16, 32]")
            early = len(config.stem_channels)
            backbone_widths = tuple(config.stem_channels) + backbone_widths[early:]
        neck_widths = tuple(scale_width(c, width, multiple) for c in NECK_WIDTHS[:levels])
        chain_depth = scale_depth(4, config.depth)
        stages = len(backbone_widths) - 1
        given = config.backbone_chain_depths
        if len(given) > stages or (given and min(given) < 0):
            raise ValueError(f"backbone_chain_depths {list(given)}: give at most {stages} "
                             "chain lengths of 0 or more, stride 4 first")
        depths = tuple(given) + (chain_depth,) * (stages - len(given))
        conv: ConvFactory = conv_factory(config.ghost, config.ghost_kernel)
        snakes = dict(config.dsconv_chain) if config.dsconv else {}
        chain_convs = tuple(
            tuple(DSConv if i in snakes and j < scale_depth(snakes[i], config.depth) else conv
                  for j in range(depths[i]))
            for i in range(stages)
        )
        attention = None
        if config.ela:
            def attention(channels: int) -> nn.Module:
                return ELA(channels, config.ela_kernel, groups=config.ela_groups)

        self.backbone = Backbone(backbone_widths, conv, chain_convs, config.stem)
        self.neck = Neck(backbone_widths[2:], neck_widths, chain_depth, conv, attention)
        if config.kpt_detail < 0:
            raise ValueError(f"kpt_detail {config.kpt_detail}: give 0 or more channels")
        self.detail = None
        if config.kpt_detail:  # stride 4 -> stride 8: (B, c, H/4, W/4) -> (B, detail, H/8, W/8)
            self.detail = nn.Sequential(ReOrg(), Conv(4 * backbone_widths[1], config.kpt_detail,
                                                      1, 1))
        self.head = KeypointHead(tuple(2 * c for c in neck_widths), 3, config.num_classes,
                                 config.num_keypoints, strides, config.tower_depth,
                                 config.kpt_tower, config.kpt_detail)
        if config.kpt_refine < 0:
            raise ValueError(f"kpt_refine {config.kpt_refine}: give 0 or more channels")
        self.refiner = None
        if config.kpt_refine:
            self.refiner = KeypointRefiner(backbone_widths[1], config.kpt_refine,
                                           config.num_classes, config.num_keypoints, strides,
                                           patch=config.kpt_refine_patch,
                                           top=config.kpt_refine_top)
        self.register_buffer("strides", torch.tensor(strides, dtype=torch.float32))
        self.register_buffer("anchors", torch.tensor(config.anchors[:levels], dtype=torch.float32)
                             .view(levels, -1, 2))

    def forward(self, images: torch.Tensor, channels_first: bool = False) -> list[torch.Tensor]:
        """images: (B, 3, H, W) in 0-1 -> (B, 3, H / s, W / s, NO) per stride ``s``, or with
        ``channels_first`` (B, 3, NO, H / s, W / s), the same numbers before the head's permute."""
        features = self.backbone(images)
        detail = None
        if self.detail is not None:
            stride4 = features[0].detach() if self.config.kpt_detail_detach else features[0]
            detail = self.detail(stride4)
        outputs = self.head(self.neck(features[1:]), channels_first, detail)
        if self.refiner is not None:
            outputs = self.refiner(outputs, features[0], channels_first)
        return outputs

    def set_anchors(self, anchors: torch.Tensor) -> None:
        """Replace the anchors ((L, 3, 2) pixels), e.g. after fitting them to a dataset."""
        anchors = torch.as_tensor(anchors, dtype=self.anchors.dtype).view_as(self.anchors)
        self.anchors.copy_(anchors)
        rows = tuple(tuple(float(v) for v in level.flatten()) for level in anchors)
        self.config = replace(self.config, anchors=rows)

    def fuse(self) -> YOLOPose:
        """Fold BatchNorm and the implicit layers into convs for inference; returns self."""
        fuse_modules(self)
        return self
