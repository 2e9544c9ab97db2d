"""What the loss sees: the assigned cells and decoded targets of one augmented training batch.

``yolopc analyze assignment`` draws, for every image of the batch and every output level, the
targets and, for each prediction assigned to a target, its cell (filled, in the target's
class colour) and its anchor box centred on the cell. It also checks the targets as the loss
will decode them: each assigned target is encoded into the raw values of its cell
(:meth:`~yolopc.models.codec.PoseCodec.encode`) and decoded back, which must give the target's
box and keypoints; a target that its cell or anchor cannot reach would be a plain bug.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from yolopc import schema
from yolopc.config import TrainConfig
from yolopc.data.dataset import TeaShootDataset, build_dataloader, unpack_sample
from yolopc.data.imageio import write_image
from yolopc.losses.anchors import check_anchors
from yolopc.losses.assigner import LevelAssignment
from yolopc.losses.criterion import training_criterion
from yolopc.models.codec import PoseCodec, decode_boxes, decode_keypoints
from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.viz.draw import bgr, draw_shoots, make_grid


def decode_check(codec: PoseCodec, level: int, found: LevelAssignment, batch: dict[str, Any]
                 ) -> dict[str, float]:
    """Encode the assigned targets of one level at their cells, decode them back, and return
    the worst box and keypoint error in pixels and how many targets are out of reach."""
    boxes = batch["boxes"][found.target].double()
    keypoints = batch["keypoints"][found.target].double()
    labels = batch["classes"][found.target]
    if not len(boxes):
        return {"assigned": 0, "unreachable": 0, "box_error_px": 0.0, "keypoint_error_px": 0.0}
    levels = torch.full_like(found.anchor, level)
    raw = codec.encode(boxes, keypoints, labels, levels, found.anchor, found.grid_x,
                       found.grid_y, clamp=True)
    grid_xy = torch.stack((found.grid_x, found.grid_y), -1).double()
    stride = codec.strides[level]
    anchor_wh = codec.anchors[level, found.anchor].double()
    decoded = decode_boxes(raw[:, :4], grid_xy, anchor_wh, stride)
    kpts = decode_keypoints(raw[:, 5 + codec.num_classes:].view(-1, codec.num_keypoints, 3)
                            [..., :2], grid_xy, stride)
    box_error = (decoded - boxes).abs().amax(-1)
    labelled = keypoints[..., 2] > 0
    kpt_error = ((kpts - keypoints[..., :2]).norm(dim=-1) * labelled).amax(-1)
    return {"assigned": len(boxes), "unreachable": int((box_error > 1e-3).sum()),
            "box_error_px": float(box_error.max()), "keypoint_error_px": float(kpt_error.max())}


def draw_level(image: np.ndarray, found: LevelAssignment, b: int, stride: float,
               anchors_px: torch.Tensor, classes: torch.Tensor) -> np.ndarray:
    """The cells of image ``b`` assigned on one level, filled in their target's class colour
    (half transparent), with the anchor box of each assignment centred on its cell."""
    canvas = image.copy()
    overlay = image.copy()
    mine = found.image == b
    for anchor, gy, gx, target in zip(found.anchor[mine].tolist(), found.grid_y[mine].tolist(),
                                      found.grid_x[mine].tolist(), found.target[mine].tolist()):
        colour = bgr(schema.CLASS_COLOURS[schema.CLASS_NAMES[int(classes[target])]])
        x1, y1 = int(gx * stride), int(gy * stride)
        cv2.rectangle(overlay, (x1, y1), (int(x1 + stride) - 1, int(y1 + stride) - 1), colour, -1)
        w, h = anchors_px[anchor].tolist()
        cx, cy = (gx + 0.5) * stride, (gy + 0.5) * stride
        cv2.rectangle(canvas, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2),
                      int(cy + h / 2)), (255, 255, 255), 1)
    blended = cv2.addWeighted(overlay, 0.45, canvas, 0.55, 0)
    cv2.putText(blended, f"stride {stride:g}: {int(mine.sum())} assigned", (4, 14),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return blended


def analyze_assignment(data: Path, out: Path, config: TrainConfig, images: int = 4
                       ) -> dict[str, Any]:
    """Draw and check the assignment of the first augmented training batch of ``config``.

    Returns positives per target per level, the decode check of each level and the picture.
    """
    torch.manual_seed(config.seed)
    dataset = TeaShootDataset(data, "train", config.imgsz, config.augment,
                              seed=config.seed)
    batch = next(iter(build_dataloader(dataset, images, shuffle=True, seed=config.seed)))
    model = YOLOPose(preset(config.model)).eval()
    anchors, report = check_anchors(model.anchors, dataset, config.imgsz, config.anchor_t,
                                    seed=config.seed, bpr_threshold=config.anchor_bpr)
    model.set_anchors(anchors)
    criterion = training_criterion(model, config.loss, config.imgsz, config.gain_scaling)
    with torch.no_grad():
        raw = model(batch["images"])
    criterion(raw, batch)
    assignments = criterion.last_assignments
    codec = PoseCodec(model.strides.tolist(), model.anchors)
    checks = [decode_check(codec, level, found, batch) for level, found in
              enumerate(assignments)]
    rows = []
    for b in range(len(batch["images"])):
        image, shoots = unpack_sample({"image": batch["images"][b],
                                       **{k: batch[k][batch["batch_idx"] == b]
                                          for k in ("classes", "boxes", "keypoints")}})
        labelled = draw_shoots(image, shoots, labels=False)
        rows.append([labelled] + [
            draw_level(labelled, found, b, float(model.strides[level]), model.anchors[level],
                       batch["classes"])
            for level, found in enumerate(assignments)])
    picture = make_grid([tile for row in rows for tile in row], cols=len(rows[0]))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_image(out, picture)
    return {"anchors": report["message"], "assigner": config.assigner,
            "targets": int(len(batch["boxes"])), "positives_per_target": criterion.last_stats,
            "levels": checks, "picture": str(out)}
