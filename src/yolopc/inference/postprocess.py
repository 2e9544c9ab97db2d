"""Post-processing: decoded predictions -> per-image detections.

A prediction's score is objectness x its best class probability. Predictions below
``conf_threshold`` are dropped, NMS (torchvision) keeps at most ``max_det`` per image, and each
detection keeps only the keypoints its predicted class owns: a Bud1 never reports ``leaf2_top``
or ``leaf2_base`` (those slots come back as zeros, confidence 0).

NMS runs across grades by default: a shoot has one grade, so a Bud1 box and a Bud2 box on the
same shoot suppress each other and the higher score keeps its grade (``agnostic=False`` keeps
YOLOv7's NMS within each class). With ``fuse_keypoints`` above 0 (the default), each kept
detection's keypoints become the score-weighted mean of the keypoints of every candidate whose
box overlaps its own by more than that IoU (the candidates NMS removed on its behalf among
them), a vote of the neighbouring cells and anchors on each keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchvision.ops import batched_nms, box_iou

from yolopc import schema
from yolopc.inference.nms import FUSE_KEYPOINTS


@dataclass
class Detections:
    """Detections of one image, in the network's input pixels unless mapped back.

    boxes: (M, 4) xyxy pixels; scores: (M,); classes: (M,) int64;
    keypoints: (M, K, 3) (x, y pixels, confidence 0-1), slots the class does not own all zero.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    classes: torch.Tensor
    keypoints: torch.Tensor

    def __len__(self) -> int:
        return len(self.scores)

    def to(self, device: torch.device | str) -> Detections:
        return Detections(self.boxes.to(device), self.scores.to(device),
                          self.classes.to(device), self.keypoints.to(device))


def class_keypoint_mask(classes: torch.Tensor) -> torch.Tensor:
    """(M,) class ids -> (M, K) bool: True where the class owns the keypoint slot."""
    table = torch.tensor(schema.CLASS_KEYPOINT_MASK, dtype=torch.bool, device=classes.device)
    return table[classes]


def fused_keypoints(kept_boxes: torch.Tensor, boxes: torch.Tensor, scores: torch.Tensor,
                    keypoints: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Score-weighted mean keypoints of the candidates around each kept box.

    Args:
        kept_boxes: (M, 4) xyxy pixels of the detections NMS kept.
        boxes, scores, keypoints: (N, 4), (N,), (N, K, 3) of every candidate (the kept ones
            among them).
        iou_threshold: a candidate votes for a kept box when their IoU is above it.

    Returns:
        (M, K, 3): x, y the weighted mean of the voters', confidence likewise. A kept box is
        its own voter (IoU 1), so every row has at least one.
    """
    if len(kept_boxes) == 0:
        return keypoints[:0]
    weights = (box_iou(kept_boxes, boxes) > iou_threshold) * scores  # (M, N)
    weights = weights / weights.sum(dim=1, keepdim=True).clamp(min=1e-12)
    return torch.einsum("mn,nkc->mkc", weights, keypoints)


def postprocess(decoded: dict[str, torch.Tensor], conf_threshold: float = 0.001,
                iou_threshold: float = 0.65, max_det: int = 300,
                max_candidates: int = 30000, agnostic: bool = True,
                fuse_keypoints: float = FUSE_KEYPOINTS) -> list[Detections]:
    """Per image detections from ``PoseCodec.decode`` output (batched, see its docstring).

    Args:
        decoded: ``boxes`` (B, N, 4), ``objectness`` (B, N), ``class_scores`` (B, N, C),
            ``keypoints`` (B, N, K, 3).
        conf_threshold: lowest score kept (0.001 for evaluation, higher for deployment).
        iou_threshold: NMS IoU.
        max_det: most detections per image.
        max_candidates: most predictions entering NMS, by score.
        agnostic: NMS across classes (one grade per shoot); False: within each class.
        fuse_keypoints: the IoU above which candidates vote on a kept detection's keypoints
            (:func:`fused_keypoints`); 0 keeps each detection's own.
    """
    results = []
    class_conf, classes = decoded["class_scores"].max(-1)
    scores_all = decoded["objectness"] * class_conf
    for b in range(scores_all.shape[0]):
        scores = scores_all[b]
        keep = scores > conf_threshold
        if keep.sum() > max_candidates:
            keep &= scores >= scores.topk(max_candidates).values[-1]
        boxes = decoded["boxes"][b][keep].float()
        scores, cls = scores[keep].float(), classes[b][keep]
        kpts = decoded["keypoints"][b][keep].float()
        groups = torch.zeros_like(cls) if agnostic else cls
        chosen = batched_nms(boxes, scores, groups, iou_threshold)[:max_det]
        if fuse_keypoints > 0:
            kept_kpts = fused_keypoints(boxes[chosen], boxes, scores, kpts, fuse_keypoints)
        else:
            kept_kpts = kpts[chosen]
        boxes, scores, cls = boxes[chosen], scores[chosen], cls[chosen]
        kpts = kept_kpts * class_keypoint_mask(cls).unsqueeze(-1)
        results.append(Detections(boxes, scores, cls, kpts))
    return results


def scale_to_original(detections: Detections, ratio: tuple[float, float],
                      pad: tuple[float, float]) -> Detections:
    """Map detections from letterboxed pixels back to the original image's pixels.

    ``ratio`` (x, y) and ``pad`` (left, top) as the loader's ``RatioPad``: original =
    (letterboxed - pad) / ratio. Absent keypoint slots stay zero.
    """
    device = detections.boxes.device
    ratio_t = torch.tensor(ratio, dtype=torch.float32, device=device)
    pad_t = torch.tensor(pad, dtype=torch.float32, device=device)
    boxes = ((detections.boxes.view(-1, 2, 2) - pad_t) / ratio_t).view(-1, 4)
    kpts = detections.keypoints.clone()
    owned = class_keypoint_mask(detections.classes)
    kpts[..., :2] = torch.where(owned.unsqueeze(-1), (kpts[..., :2] - pad_t) / ratio_t,
                                torch.zeros_like(kpts[..., :2]))
    return Detections(boxes, detections.scores, detections.classes, kpts)
