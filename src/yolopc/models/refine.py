"""A second look at each keypoint: stride-4 features read where the head put it.

The head places a keypoint from the features of its box's cell (stride 8 or coarser), so a
keypoint's last few pixels come from coarse features. :class:`KeypointRefiner` decodes every
candidate's keypoints to pixels, samples a stride-4 feature map at each one (bilinear, with
the position detached; or a ``patch`` x ``patch`` grid of points around it, one fine cell
apart), and a small per-slot MLP predicts a shift in pixels that is folded back into the raw
keypoint values. The raw output keeps its layout
``(B, A, H, W, 5 + nc + 3K)``, so decoding, the loss and the export read it unchanged. The
MLP's last layer starts at zero: a new refiner changes nothing until it has learnt.

With ``top`` > 0 only the ``top`` candidates of each image with the highest objectness (over
all levels) are refined, the others keep the head's keypoints: the refiner's cost then no
longer grows with the number of candidates (6300 at 320 px, 25200 at 640), most of which NMS
drops and the loss never reads.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from yolopc.models.codec import decode_keypoints, make_grid
from yolopc.models.common import Conv

FINE_STRIDE = 4
"""Stride of the feature map the refiner samples (the backbone's first stage)."""


class KeypointRefiner(nn.Module):
    """Raw head outputs -> the same outputs with each keypoint's x, y shifted.

    Args:
        in_channels: channels of the stride-4 backbone stage.
        channels: channels of the sampled map and of the MLP's hidden layer.
        num_classes, num_keypoints: 2 and 6 for tea shoots.
        strides: pixels per cell of each output level, e.g. ``(8, 16, 32)``.
        reach: pixels of shift per unit of the MLP's output (the fine map's stride).
        patch: points sampled per keypoint, ``patch`` x ``patch`` around it, ``FINE_STRIDE``
            pixels apart (1: the keypoint alone; odd).
        top: candidates refined per image, those of highest objectness (0: every one).
    """

    def __init__(self, in_channels: int, channels: int, num_classes: int, num_keypoints: int,
                 strides: tuple[float, ...], reach: float = FINE_STRIDE, patch: int = 1,
                 top: int = 0) -> None:
        super().__init__()
        if top < 0:
            raise ValueError(f"kpt_refine_top {top}: give 0 (every candidate) or more")
        self.top = top
        if patch < 1 or patch % 2 == 0:
            raise ValueError(f"kpt_refine_patch {patch}: give an odd number, 1 or more")
        steps = torch.arange(patch, dtype=torch.float32) - (patch - 1) / 2
        offsets = torch.stack(torch.meshgrid(steps, steps, indexing="xy"), dim=-1)
        self.register_buffer("offsets", offsets.reshape(1, 1, patch * patch, 2) * FINE_STRIDE,
                             persistent=False)  # pixels, (1, 1, P, 2) x then y
        self.num_keypoints = num_keypoints
        self.kpt_start = 5 + num_classes
        self.strides = tuple(float(s) for s in strides)
        self.reach = float(reach)
        self.fine = nn.Sequential(Conv(in_channels, channels, 1), Conv(channels, channels, 3))
        self.mlp = SlotMLP(num_keypoints, patch * patch * channels, channels, 2)

    def forward(self, outputs: list[torch.Tensor], stride4: torch.Tensor,
                channels_first: bool = False) -> list[torch.Tensor]:
        """outputs: (B, A, H_l, W_l, NO) per level, or (B, A, NO, H_l, W_l) with
        ``channels_first``; stride4: (B, in_channels, H / 4, W / 4) -> outputs alike."""
        fine = self.fine(stride4)
        levels = [x.permute(0, 1, 3, 4, 2) if channels_first else x for x in outputs]
        refined = self._refine(levels, fine)
        return [x.permute(0, 1, 4, 2, 3) if channels_first else x for x in refined]

    def _refine(self, levels: list[torch.Tensor], fine: torch.Tensor) -> list[torch.Tensor]:
        """Every level's (B, A, H, W, NO) raw -> the same with the keypoints' raw x, y shifted:
        every candidate's, or with ``top`` those of each image's ``top`` candidates of highest
        objectness. The candidates of all levels are refined together, flattened to (B, N)."""
        # explicit dimensions throughout, no ellipsis: the ONNX export keeps H and W dynamic
        b, k = levels[0].shape[0], self.num_keypoints
        raws, pixels, objectness, scales, sizes = [], [], [], [], []
        for x, stride in zip(levels, self.strides):
            _, a, h, w, _ = x.shape
            kxy = x[:, :, :, :, self.kpt_start:].reshape(b, a, h, w, k, 3)[:, :, :, :, :, 0:2]
            grid = make_grid(h, w, x.device, x.dtype).view(1, 1, h, w, 2)  # cells
            raws.append(kxy.reshape(b, a * h * w, k, 2))
            pixels.append(decode_keypoints(kxy.detach(), grid, stride).reshape(b, a * h * w, k, 2))
            objectness.append(x[:, :, :, :, 4].detach().reshape(b, a * h * w))
            scales.append(torch.full((a * h * w,), self.reach / (2 * stride), device=x.device,
                                     dtype=x.dtype))  # raw units (2 * stride px) per unit
            sizes.append(a * h * w)
        pixels, scales = torch.cat(pixels, dim=1), torch.cat(scales)  # (B, N, K, 2), (N,)
        if self.top:
            objectness = torch.cat(objectness, dim=1)  # (B, N)
            top = min(self.top, objectness.shape[1])
            index = objectness.topk(top, dim=1).indices  # (B, T)
            where = index.reshape(b, top, 1, 1).expand(b, top, k, 2)
            shift = self._shift(pixels.gather(1, where), fine)  # (B, T, K, 2)
            shift = shift * scales[index].reshape(b, top, 1, 1)
            delta = torch.zeros_like(pixels).scatter(1, where, shift)  # (B, N, K, 2) raw units
        else:
            delta = self._shift(pixels, fine) * scales.reshape(1, -1, 1, 1)
        refined = []
        for x, raw, part in zip(levels, raws, delta.split(sizes, dim=1)):
            _, a, h, w, _ = x.shape
            kpt = x[:, :, :, :, self.kpt_start:].reshape(b, a * h * w, k, 3)
            kpt = torch.cat((raw + part, kpt[:, :, :, 2:3]), dim=3).reshape(b, a, h, w, 3 * k)
            refined.append(torch.cat((x[:, :, :, :, :self.kpt_start], kpt), dim=4))
        return refined

    def _shift(self, pixels: torch.Tensor, fine: torch.Tensor) -> torch.Tensor:
        """pixels: (B, N, K, 2) keypoints, x y pixels -> (B, N, K, 2) the MLP's shifts, in
        units of ``reach`` pixels."""
        b, n, k, _ = pixels.shape
        c, points = fine.shape[1], self.offsets.shape[2]
        # grid_sample's (-1, 1) spans the fine map's outer edges: the image's W x H pixels
        width, height = fine.shape[3] * FINE_STRIDE, fine.shape[2] * FINE_STRIDE
        where = pixels.reshape(b, n * k, 1, 2) + self.offsets.to(pixels.dtype)  # (B, NK, P, 2)
        where = torch.cat((where[:, :, :, 0:1] / width, where[:, :, :, 1:2] / height),
                          dim=3) * 2 - 1
        sampled = F.grid_sample(fine, where, mode="bilinear", padding_mode="border",
                                align_corners=False)  # (B, C, NK, P)
        sampled = sampled.reshape(b, c, n, k, points).permute(0, 3, 2, 4, 1)
        sampled = sampled.reshape(b, k, n, points * c)  # (B, K, N, P*C)
        return self.mlp(sampled).permute(0, 2, 1, 3)  # (B, N, K, 2)


class SlotMLP(nn.Module):
    """One two-layer MLP per keypoint slot: ``(B, K, N, c_in) -> (B, K, N, c_out)``.

    Batched matrix products rather than a grouped convolution (several times faster on a
    CPU). The last layer starts at zero, so a new MLP outputs zeros.
    """

    def __init__(self, slots: int, in_channels: int, hidden: int, out_channels: int) -> None:
        super().__init__()
        bound = 1 / math.sqrt(in_channels)  # nn.Linear's initial range
        self.weight1 = nn.Parameter(torch.empty(slots, in_channels, hidden).uniform_(-bound, bound))
        self.bias1 = nn.Parameter(torch.empty(slots, 1, hidden).uniform_(-bound, bound))
        self.weight2 = nn.Parameter(torch.zeros(slots, hidden, out_channels))
        self.bias2 = nn.Parameter(torch.zeros(slots, 1, out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hidden = F.silu(torch.matmul(x, self.weight1) + self.bias1)
        return torch.matmul(hidden, self.weight2) + self.bias2
