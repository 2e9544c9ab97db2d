"""Post-processing, the one path from decoded predictions to an image's shoots.

``yolopc predict``, ``serve``, ``val`` and the validation during training all run it, for a
checkpoint and an ONNX model alike: score = objectness x best class probability, confidence
filter, greedy NMS across grades (or within each grade), optional keypoint fusion, at most
``max_det`` shoots, each keeping only the keypoint slots its grade owns; then
:func:`scale_to_original` maps them from the letterboxed input back to the image's pixels. It
needs numpy alone, so the ONNX Runtime path runs without torch.

NMS runs across grades by default: a shoot has one grade, so a Bud1 box and a Bud2 box on the
same shoot suppress each other and the higher score keeps its grade (``agnostic=False`` keeps
YOLOv7's NMS within each grade). With ``fuse_keypoints`` above 0 (the default), each kept
shoot's keypoints become the score-weighted mean of the keypoints of every candidate whose box
overlaps its own by more than that IoU, a vote of the neighbouring cells and anchors.
"""

from __future__ import annotations

import numpy as np

from yolopc import schema
from yolopc.detections import Detections

FUSE_KEYPOINTS = 0.65
"""Default IoU above which the candidates around a kept shoot vote on its keypoints (0: each
shoot keeps its own; docs/keypoints.md has the measurement behind the value)."""


def box_iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) xyxy box with (N, 4) boxes -> (N,)."""
    top_left = np.maximum(box[:2], boxes[:, :2])
    bottom_right = np.minimum(box[2:], boxes[:, 2:])
    inter = np.clip(bottom_right - top_left, 0, None).prod(axis=1)
    area = np.clip(box[2:] - box[:2], 0, None).prod()
    areas = np.clip(boxes[:, 2:] - boxes[:, :2], 0, None).prod(axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float,
        max_keep: int | None = None) -> np.ndarray:
    """Greedy NMS: indices of the kept boxes, by descending score (as ``torchvision.ops.nms``:
    a box is dropped when its IoU with a kept, higher-scoring box is above the threshold).
    ``max_keep``: stop after that many (the first ``max_keep`` of the full answer)."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        best = order[0]
        keep.append(best)
        if order.size == 1 or len(keep) == max_keep:
            break
        rest = order[1:]
        order = rest[box_iou_one_to_many(boxes[best], boxes[rest]) <= iou_threshold]
    return np.asarray(keep, np.int64)


def batched_nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
                iou_threshold: float, max_keep: int | None = None) -> np.ndarray:
    """NMS within each class (boxes of different classes never suppress each other), by
    offsetting every class into its own coordinate range, as torchvision does."""
    if boxes.size == 0:
        return np.zeros((0,), np.int64)
    offsets = classes.astype(np.float64)[:, None] * (float(boxes.max()) + 1.0)
    return nms(boxes.astype(np.float64) + offsets, scores, iou_threshold, max_keep)


def fused_keypoints(kept_boxes: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
                    keypoints: np.ndarray, iou_threshold: float) -> np.ndarray:
    """(M, K, 3) score-weighted mean keypoints of the candidates (N, 4) / (N,) / (N, K, 3)
    whose box overlaps each kept (M, 4) box by more than ``iou_threshold``. A kept box is its
    own voter (IoU 1), so every row has at least one."""
    if len(kept_boxes) == 0:
        return keypoints[:0]
    iou = np.stack([box_iou_one_to_many(box, boxes) for box in kept_boxes])
    weights = (iou > iou_threshold) * scores
    weights = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    return np.einsum("mn,nkc->mkc", weights, keypoints)


def postprocess_image(predictions: np.ndarray, conf_threshold: float = 0.25,
                      iou_threshold: float = 0.45, max_det: int = 300,
                      max_candidates: int = 30000, agnostic: bool = True,
                      fuse_keypoints: float = FUSE_KEYPOINTS) -> Detections:
    """(N, 5 + C + 3K) decoded predictions of one image (boxes xyxy px, objectness, class
    scores, keypoints (x, y, conf) x K) -> its shoots after filtering and NMS.

    agnostic: NMS across classes (one grade per shoot); False: within each class.
    fuse_keypoints: 0 keeps each shoot's own keypoints; above 0, the IoU above which
    candidates vote on a kept shoot's keypoints (:func:`fused_keypoints`)."""
    num_classes = schema.NUM_CLASSES
    boxes = predictions[:, :4]
    class_scores = predictions[:, 5:5 + num_classes]
    classes = class_scores.argmax(axis=1)
    scores = predictions[:, 4] * class_scores[np.arange(len(classes)), classes]
    keep = np.flatnonzero(scores > conf_threshold)
    if keep.size > max_candidates:
        keep = keep[np.argsort(-scores[keep], kind="stable")[:max_candidates]]
    groups = np.zeros_like(classes[keep]) if agnostic else classes[keep]
    chosen = keep[batched_nms(boxes[keep], scores[keep], groups, iou_threshold, max_det)]
    all_keypoints = predictions[:, 5 + num_classes:].reshape(len(predictions), -1, 3)
    if fuse_keypoints > 0:
        keypoints = fused_keypoints(boxes[chosen], boxes[keep], scores[keep],
                                    all_keypoints[keep], fuse_keypoints)
    else:
        keypoints = all_keypoints[chosen]
    owned = np.asarray(schema.CLASS_KEYPOINT_MASK, bool)[classes[chosen]]
    keypoints = np.where(owned[..., None], keypoints, 0.0)
    return Detections(classes=classes[chosen].astype(np.int64),
                      scores=scores[chosen].astype(np.float64),
                      boxes=boxes[chosen].astype(np.float64),
                      keypoints=keypoints.astype(np.float64))


def scale_to_original(shoots: Detections, ratio: tuple[float, float],
                      pad: tuple[float, float], width: int, height: int) -> Detections:
    """Letterboxed pixels -> the original image's pixels: ``(p - pad) / ratio``; boxes are
    clipped to the ``width`` x ``height`` image, keypoints are not (a tip may leave the frame).
    Absent slots stay zero."""
    ratio_xy, pad_xy = np.asarray(ratio, np.float64), np.asarray(pad, np.float64)
    boxes = ((shoots.boxes.reshape(-1, 2, 2) - pad_xy) / ratio_xy).reshape(-1, 4)
    boxes[:, 0::2] = boxes[:, 0::2].clip(0, width)
    boxes[:, 1::2] = boxes[:, 1::2].clip(0, height)
    keypoints = shoots.keypoints.copy()
    owned = np.asarray(schema.CLASS_KEYPOINT_MASK, bool)[shoots.classes]
    keypoints[..., :2] = np.where(owned[..., None], (keypoints[..., :2] - pad_xy) / ratio_xy, 0.0)
    return Detections(classes=shoots.classes, scores=shoots.scores, boxes=boxes,
                      keypoints=keypoints)
