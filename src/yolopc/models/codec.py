"""Encode targets into, and decode predictions from, the raw output of the YOLOv7-pose head.

Per output level ``l`` the head returns a raw tensor ``(B, A, H_l, W_l, NO)`` with
``NO = 4 + 1 + nc + 3 * K``, laid out per anchor as
``(tx, ty, tw, th, obj, cls_0 .. cls_{nc-1}, kx_0, ky_0, kc_0 .. kx_{K-1}, ky_{K-1}, kc_{K-1})``,
all logits or raw values. The parametrisation is YOLOv7-pose's:

- box centre ``(sigmoid(txy) * 2 - 0.5 + grid_xy) * stride``: within (-0.5, 1.5) cells of the
  cell's top-left corner;
- box size ``(sigmoid(twh) * 2) ** 2 * anchor_wh``: between 0 and 4 times the anchor;
- keypoint ``(kxy * 2 - 0.5 + grid_xy) * stride``, with no sigmoid: anywhere in the image;
- objectness, class scores and keypoint confidences: sigmoids of their logits.

Cell ``(i, j)`` (row ``i``, column ``j``) has ``grid_xy = (j, i)``: x is the column.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from yolopc.schema import NUM_CLASSES, NUM_KEYPOINTS

LOGIT = 10.0
"""The logit :meth:`PoseCodec.encode` writes for a 1; a 0 gets ``-LOGIT``. sigmoid(10) = 0.99995."""

_P_MIN, _P_MAX = 1.0 / (1.0 + math.exp(LOGIT)), 1.0 / (1.0 + math.exp(-LOGIT))


def make_grid(
    h: int, w: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Top-left corners of the cells of an ``h x w`` feature map.

    Returns:
        (H, W, 2) in cells: ``grid[i, j] = (j, i)``, x (column) first.
    """
    gy, gx = torch.meshgrid(
        torch.arange(h, device=device, dtype=dtype),
        torch.arange(w, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack((gx, gy), dim=-1)


def decode_boxes(
    txywh: Tensor, grid_xy: Tensor, anchor_wh: Tensor, stride: float | Tensor
) -> Tensor:
    """Raw box values -> boxes.

    Args:
        txywh: (..., 4) raw ``(tx, ty, tw, th)``, before any sigmoid.
        grid_xy: (..., 2) the prediction's cell ``(column, row)``, in cells.
        anchor_wh: (..., 2) its anchor's width and height, pixels.
        stride: pixels per cell; a number, or a tensor (..., 1) per prediction.

    Returns:
        (..., 4) xyxy pixels. The formula is linear in ``stride`` and ``anchor_wh``: with
        ``stride=1`` and anchors in cells, the boxes come out in cells.
    """
    txy, twh = (txywh.sigmoid() * 2).split(2, dim=-1)
    centre = (txy - 0.5 + grid_xy) * stride
    half = twh.pow(2) * anchor_wh / 2
    return torch.cat((centre - half, centre + half), dim=-1)


def decode_keypoints(kxy: Tensor, grid_xy: Tensor, stride: float | Tensor) -> Tensor:
    """Raw keypoint offsets -> keypoint positions (no sigmoid, as in YOLOv7-pose).

    Args:
        kxy: (..., K, 2) raw ``(kx, ky)`` per keypoint slot.
        grid_xy: (..., 2) the prediction's cell ``(column, row)``, in cells.
        stride: pixels per cell; a number, or a tensor (..., 1, 1) per prediction.

    Returns:
        (..., K, 2) x, y pixels (cells with ``stride=1``).
    """
    return (kxy * 2 - 0.5 + grid_xy.unsqueeze(-2)) * stride


class PoseCodec:
    """Maps between the head's raw output and boxes, scores and keypoints.

    Args:
        strides: (L,) pixels per cell of each output level, e.g. ``(8, 16, 32, 64)``.
        anchors: (L, A, 2) anchor ``(w, h)`` per level, pixels.
        num_classes: ``nc``, class logits per anchor.
        num_keypoints: ``K``, keypoint slots per anchor.
    """

    def __init__(
        self,
        strides: Sequence[float],
        anchors: Tensor,
        num_classes: int = NUM_CLASSES,
        num_keypoints: int = NUM_KEYPOINTS,
    ) -> None:
        anchors = torch.as_tensor(anchors, dtype=torch.float32)
        if anchors.ndim != 3 or anchors.shape[-1] != 2 or anchors.shape[0] != len(strides):
            raise ValueError(
                f"anchors must be (L, A, 2) with L = {len(strides)} strides, got "
                f"{tuple(anchors.shape)}"
            )
        self.strides = tuple(float(s) for s in strides)
        self.anchors = anchors
        self.num_anchors = anchors.shape[1]
        self.num_classes = num_classes
        self.num_keypoints = num_keypoints
        self.num_outputs = 5 + num_classes + 3 * num_keypoints

    def decode(self, raw: Sequence[Tensor]) -> dict[str, Tensor]:
        """Raw head output -> flat predictions over all levels, anchors and cells.

        Args:
            raw: one (B, A, H_l, W_l, NO) tensor per level, in the order of ``strides``.

        Returns:
            A dict of tensors over ``N = sum_l A * H_l * W_l`` predictions, ordered level by level,
            then by anchor, then by row (y), then by column (x), the fastest; within a level this
            is ``raw[l].flatten(1, 3)``'s order:

            - ``boxes`` (B, N, 4) xyxy pixels;
            - ``objectness`` (B, N) in [0, 1];
            - ``class_scores`` (B, N, nc) in [0, 1], not multiplied by objectness;
            - ``keypoints`` (B, N, K, 3): x pixels, y pixels, confidence in [0, 1];
            - ``level``, ``anchor``, ``grid_x``, ``grid_y`` (N,) int64: prediction ``n`` comes
              from ``raw[level[n]][:, anchor[n], grid_y[n], grid_x[n]]``.
        """
        if len(raw) != len(self.strides):
            raise ValueError(f"expected {len(self.strides)} levels, got {len(raw)}")
        parts: dict[str, list[Tensor]] = {}
        for level, (x, stride) in enumerate(zip(raw, self.strides)):
            expected = (self.num_anchors, self.num_outputs)  # checked eagerly: traced shapes vary
            if not torch.jit.is_tracing() and (x.ndim != 5 or (x.shape[1], x.shape[4]) != expected):
                raise ValueError(
                    f"level {level}: expected (B, {self.num_anchors}, H, W, {self.num_outputs}), "
                    f"got {tuple(x.shape)}"
                )
            cells = make_grid(x.shape[2], x.shape[3], x.device, torch.int64)  # (H, W, 2)
            grid = cells.to(x.dtype)
            anchor_wh = self.anchors[level].to(x.device, x.dtype).view(-1, 1, 1, 2)
            box, obj, cls, kpt = x.split((4, 1, self.num_classes, 3 * self.num_keypoints), -1)
            kpt = kpt.unflatten(-1, (self.num_keypoints, 3))
            keypoints = torch.cat(
                (decode_keypoints(kpt[..., :2], grid, stride), kpt[..., 2:].sigmoid()), dim=-1
            )
            anchor = torch.arange(self.num_anchors, device=x.device).view(-1, 1, 1)
            anchor = anchor + torch.zeros_like(cells[..., 0])  # (A, H, W)
            found = {
                "boxes": decode_boxes(box, grid, anchor_wh, stride).flatten(1, 3),
                "objectness": obj.sigmoid().flatten(1, 4),
                "class_scores": cls.sigmoid().flatten(1, 3),
                "keypoints": keypoints.flatten(1, 3),
                "level": torch.full_like(anchor, level).flatten(),
                "anchor": anchor.flatten(),
                "grid_x": (cells[..., 0] + torch.zeros_like(anchor)).flatten(),
                "grid_y": (cells[..., 1] + torch.zeros_like(anchor)).flatten(),
            }
            for key, value in found.items():
                parts.setdefault(key, []).append(value)
        return {key: torch.cat(values, dim=0 if values[0].ndim == 1 else 1)
                for key, values in parts.items()}

    def decode_rows(self, maps: Sequence[Tensor]) -> Tensor:
        """Channel-first raw output -> one row per prediction, in few tensor operations.

        The same numbers as :meth:`decode`'s ``boxes``, ``objectness``, ``class_scores`` and
        flattened ``keypoints`` concatenated (to float rounding), in the same order, computed on
        all channels at once: ``v = raw * k_raw + s * k_sig + s^2 * k_square + offset`` with
        ``s = sigmoid(raw)`` and per-channel constants, then a (NO, NO) product per level that
        turns centre and size into corners and reads the channels as the last axis. The form
        the ONNX export uses: a dozen graph operations per level instead of forty, and no
        transposing copy (ONNX Runtime folds the transpose into the product).

        Args:
            maps: one (B, A, NO, H_l, W_l) tensor per level, in the order of ``strides``: the
                head's raw output before its permute (``YOLOPose(images, channels_first=True)``).

        Returns:
            (B, N, NO): ``x1, y1, x2, y2`` pixels, objectness, ``nc`` class scores, then ``K``
            times ``(x px, y px, conf)``.
        """
        if len(maps) != len(self.strides):
            raise ValueError(f"expected {len(self.strides)} levels, got {len(maps)}")
        no, first_keypoint = self.num_outputs, 5 + self.num_classes
        # channel c's role; plain lists, so that the constants trace as constants
        role = ["x", "y", "w", "h"] + ["score"] * (first_keypoint - 4) + ["kx", "ky", "score"] * (
            self.num_keypoints)
        grid_x = [float(r in ("x", "kx")) for r in role]
        grid_y = [float(r in ("y", "ky")) for r in role]
        # (cx, cy, w, h) -> (cx - w/2, cy - h/2, cx + w/2, cy + h/2); the other channels as they are
        corners = [[float(i == j) for j in range(no)] for i in range(no)]
        corners[0][:4], corners[1][:4] = [1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0]
        corners[2][:4], corners[3][:4] = [-0.5, 0.0, 0.5, 0.0], [0.0, -0.5, 0.0, 0.5]
        to_corners = torch.tensor(corners).to(maps[0])
        rows = []
        for level, (x, stride) in enumerate(zip(maps, self.strides)):
            h, w = x.shape[3], x.shape[4]
            # keypoints (k * 2 - 0.5 + grid) * stride; box centre (2 s - 0.5 + grid) * stride;
            # box size (2 s)^2 * anchor; scores s
            k_raw = [2 * stride if r in ("kx", "ky") else 0.0 for r in role]
            k_sig = [2 * stride if r in ("x", "y") else float(r == "score") for r in role]
            anchor_wh = self.anchors[level].to(x)  # (A, 2) pixels
            k_square = torch.cat((torch.zeros_like(anchor_wh), 4 * anchor_wh,
                                  anchor_wh.new_zeros(len(anchor_wh), no - 4)), dim=1)
            cells = make_grid(h, w, x.device, x.dtype).view(-1, 2) - 0.5  # (H * W, 2)
            offset = (torch.tensor([grid_x, grid_y]).to(x).T @ cells.T * stride).view(no, h, w)
            s = x.sigmoid()
            v = (x * torch.tensor(k_raw).to(x).view(no, 1, 1)
                 + s * torch.tensor(k_sig).to(x).view(no, 1, 1)
                 + s * s * k_square.view(-1, no, 1, 1) + offset)
            # (B, A, NO, H * W) -> (B, A, H * W, NO) by the product itself: no copy before it
            rows.append((v.flatten(3).transpose(2, 3) @ to_corners).flatten(1, 2))
        return torch.cat(rows, dim=1)

    def encode(
        self,
        boxes: Tensor,
        keypoints: Tensor,
        labels: Tensor,
        level: Tensor,
        anchor: Tensor,
        grid_x: Tensor,
        grid_y: Tensor,
        clamp: bool = False,
    ) -> Tensor:
        """Targets with their assignments -> the raw values :meth:`decode` maps back to them.

        Args:
            boxes: (M, 4) xyxy pixels.
            keypoints: (M, K, 3) x pixels, y pixels, visibility (0 absent, 1 occluded,
                2 visible). Positions are encoded whatever the visibility.
            labels: (M,) class ids.
            level, anchor, grid_x, grid_y: (M,) integer; the output level, anchor and cell
                (column ``grid_x``, row ``grid_y``) each target is assigned to.
            clamp: what to do with a box the assignment cannot reach (centre offset outside
                (-0.5, 1.5) cells, or width or height outside (0, 4) anchors). False: raise
                ValueError naming the first such target. True: clamp every raw box value into
                ``[-LOGIT, LOGIT]``, so the decoded box is the nearest one within reach.

        Returns:
            (M, NO) raw values in the head's layout, in ``boxes``'s dtype: objectness ``LOGIT``;
            ``LOGIT`` for the target's class and ``-LOGIT`` for the others; keypoint confidence
            ``LOGIT`` where visibility > 0, else ``-LOGIT``.
        """
        m, k = boxes.shape[0], self.num_keypoints
        if boxes.shape != (m, 4) or keypoints.shape != (m, k, 3):
            raise ValueError(
                f"expected boxes (M, 4) and keypoints (M, {k}, 3), got {tuple(boxes.shape)} "
                f"and {tuple(keypoints.shape)}"
            )
        strides = torch.tensor(self.strides, dtype=boxes.dtype, device=boxes.device)[level]
        stride = strides.unsqueeze(-1)  # (M, 1)
        anchor_wh = self.anchors.to(boxes.device, boxes.dtype)[level, anchor]  # (M, 2)
        grid_xy = torch.stack((grid_x, grid_y), dim=-1).to(boxes.dtype)
        offset = (boxes[:, :2] + boxes[:, 2:]) / 2 / stride - grid_xy  # cells
        ratio = (boxes[:, 2:] - boxes[:, :2]) / anchor_wh  # anchors
        p = torch.cat(((offset + 0.5) / 2, ratio.clamp(min=0).sqrt() / 2), dim=-1)  # sigmoids
        if clamp:
            p = p.clamp(_P_MIN, _P_MAX)
        else:
            unreachable = ~((p > 0) & (p < 1)).all(dim=-1)
            if unreachable.any():
                i = int(unreachable.nonzero()[0])
                raise ValueError(
                    f"target {i} cannot be reached from level {int(level[i])}, anchor "
                    f"{int(anchor[i])}, cell (x={int(grid_x[i])}, y={int(grid_y[i])}): centre "
                    f"offset {offset[i].tolist()} cells must lie in (-0.5, 1.5) and size "
                    f"{ratio[i].tolist()} anchors in (0, 4) ({int(unreachable.sum())} of {m} "
                    "targets are out of reach; pass clamp=True to clamp them)"
                )
        kxy = (keypoints[..., :2] / stride.unsqueeze(-1) - grid_xy.unsqueeze(-2) + 0.5) / 2
        kconf = torch.where(keypoints[..., 2:] > 0, LOGIT, -LOGIT).to(boxes.dtype)
        one_hot = F.one_hot(labels.long(), self.num_classes).to(boxes.dtype)
        return torch.cat(
            (
                torch.logit(p),
                torch.full_like(boxes[:, :1], LOGIT),
                (one_hot * 2 - 1) * LOGIT,
                torch.cat((kxy, kconf), dim=-1).flatten(1),
            ),
            dim=-1,
        )
