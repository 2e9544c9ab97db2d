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


def box_areas(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy boxes -> (N,) areas (0 for an inverted box)."""
    return (np.clip(boxes[:, 2] - boxes[:, 0], 0, None)
            * np.clip(boxes[:, 3] - boxes[:, 1], 0, None))


def box_iou_matrix(a: np.ndarray, b: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(M, 4) and (N, 4) xyxy boxes -> (M, N) IoU (0 where the union is empty), computed
    ``chunk`` rows of ``a`` at a time so that memory stays at a few (chunk, N) arrays."""
    areas_a, areas_b = box_areas(a), box_areas(b)
    rows = []
    for start in range(0, len(a), chunk):
        part = a[start:start + chunk, None, :]
        w = np.clip(np.minimum(part[..., 2], b[:, 2]) - np.maximum(part[..., 0], b[:, 0]),
                    0, None)
        h = np.clip(np.minimum(part[..., 3], b[:, 3]) - np.maximum(part[..., 1], b[:, 1]),
                    0, None)
        inter = w * h
        union = areas_a[start:start + chunk, None] + areas_b - inter
        rows.append(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0))
    return np.concatenate(rows) if rows else np.zeros((0, len(b)), np.result_type(a, b))


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float,
        max_keep: int | None = None) -> np.ndarray:
    """Greedy NMS: indices of the kept boxes, by descending score (as ``torchvision.ops.nms``:
    a box is dropped when its IoU with a kept, higher-scoring box is above the threshold).
    ``max_keep``: stop after that many (the first ``max_keep`` of the full answer)."""
    order = np.argsort(-scores, kind="stable")
    ranked = boxes[order]  # by descending score: every box meets the higher ones before it
    x1, y1, x2, y2 = (np.ascontiguousarray(ranked[:, i]) for i in range(4))
    areas = box_areas(ranked)
    suppressed = np.zeros(len(order), bool)
    keep = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(order[i])
        if len(keep) == max_keep:
            break
        w = np.clip(np.minimum(x2[i], x2[i + 1:]) - np.maximum(x1[i], x1[i + 1:]), 0, None)
        h = np.clip(np.minimum(y2[i], y2[i + 1:]) - np.maximum(y1[i], y1[i + 1:]), 0, None)
        inter = w * h
        union = areas[i] + areas[i + 1:] - inter
        suppressed[i + 1:] |= np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0) > (
            iou_threshold)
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
    iou = box_iou_matrix(kept_boxes, boxes)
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
