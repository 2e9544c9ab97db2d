"""Keypoint similarity and error: OKS as pycocotools computes it, normalised error, APK and NME;
the picking point's error; the keypoint layout's spread ratio and R^2.

Shapes and units:

- predicted keypoints ``pred_xy``: (D, 6, 2) pixels (a confidence column, if any, is dropped
  by the caller: no keypoint metric reads it)
- ground-truth keypoints ``gt_keypoints``: (G, 6, 3) ``(x, y, visibility)`` pixels
- ground-truth boxes ``gt_boxes``: (G, 4) xyxy pixels; ``area = w * h`` (docs/design.md section 4)
- ``owned``: (6,) or (G, 6) bool, the slots the ground truth's class owns
  (``schema.CLASS_KEYPOINT_MASK``)

A ground-truth slot is *labelled* when its visibility is above 0 (visible or occluded) and its
class owns it. Only labelled slots count in any keypoint metric; an absent slot (visibility 0,
which includes every slot the class does not own) never does.
"""

from __future__ import annotations

import numpy as np

from yolopc import schema

EPS = np.spacing(1)
"""pycocotools adds this to the area in the OKS denominator."""


def labelled_slots(gt_keypoints: np.ndarray, owned: np.ndarray) -> np.ndarray:
    """(G, 6) bool: the slots that are labelled (visibility > 0) and owned by the class."""
    return (gt_keypoints[..., 2] > 0) & owned


def keypoint_similarity(
    pred_xy: np.ndarray,
    gt_keypoints: np.ndarray,
    gt_boxes: np.ndarray,
    owned: np.ndarray,
    sigmas: np.ndarray,
) -> np.ndarray:
    """Object keypoint similarity (OKS) of every detection with every ground truth: (D, G).

    As pycocotools' ``computeOks``: per slot ``e = d^2 / (2 sigma)^2 / (area + eps) / 2`` with
    ``d`` the distance in pixels and ``area`` the ground truth's box area, and the OKS is the
    mean of ``exp(-e)`` over the ground truth's labelled slots. A ground truth with no labelled
    slot has no keypoints to compare with; pycocotools then measures each predicted keypoint's
    distance to the ground truth's box grown by its own width and height on every side (zero
    inside it). This does the same, averaged over the slots the class owns rather than all six,
    so that absent slots never count; for Bud2 (which owns all six) the two agree exactly. Such a
    ground truth is ignored in pose AP, so its OKS only decides whether a detection on it is
    ignored or a false positive.

    ``sigmas``: (6,) per-slot sigma (``eval_oks_sigmas``).
    """
    if len(pred_xy) == 0 or len(gt_keypoints) == 0:
        return np.zeros((len(pred_xy), len(gt_keypoints)))
    x1, y1, x2, y2 = (gt_boxes[:, i][None, :, None] for i in range(4))
    w, h = x2 - x1, y2 - y1
    xd, yd = pred_xy[:, None, :, 0], pred_xy[:, None, :, 1]
    labelled = labelled_slots(gt_keypoints, owned)
    has_labels = labelled.any(axis=1)
    dx = np.where(
        has_labels[None, :, None],
        xd - gt_keypoints[None, :, :, 0],
        np.maximum(0.0, x1 - w - xd) + np.maximum(0.0, xd - (x2 + w)),
    )
    dy = np.where(
        has_labels[None, :, None],
        yd - gt_keypoints[None, :, :, 1],
        np.maximum(0.0, y1 - h - yd) + np.maximum(0.0, yd - (y2 + h)),
    )
    variances = (2.0 * np.asarray(sigmas, np.float64)) ** 2
    e = (dx**2 + dy**2) / variances / (w * h + EPS) / 2.0
    weights = np.where(has_labels[:, None], labelled, np.broadcast_to(owned, labelled.shape))
    return (np.exp(-e) * weights).sum(axis=-1) / weights.sum(axis=-1)


def normalised_errors(
    pred_xy: np.ndarray, gt_keypoints: np.ndarray, gt_boxes: np.ndarray, owned: np.ndarray
) -> np.ndarray:
    """Per-slot error of matched pairs, ``||p - g|| / sqrt(w * h)`` of the ground truth's box.

    Row ``i`` pairs ``pred_xy[i]`` (6, 2) with ``gt_keypoints[i]`` (6, 3). Returns (P, 6), a
    fraction of the box size, NaN where the ground-truth slot is not labelled.
    """
    distance = np.linalg.norm(pred_xy - gt_keypoints[..., :2], axis=-1)
    size = np.sqrt((gt_boxes[:, 2] - gt_boxes[:, 0]) * (gt_boxes[:, 3] - gt_boxes[:, 1]))
    errors = distance / size[:, None]
    return np.where(labelled_slots(gt_keypoints, owned), errors, np.nan)


def keypoint_summary(oks: np.ndarray, errors: np.ndarray, slots: tuple[int, ...]) -> dict:
    """APK, NME and per-slot NME of matched ground truths.

    ``oks``: (P,) OKS of each matched ground truth with its detection; ``errors``: (P, 6) from
    :func:`normalised_errors` (every row has at least one labelled slot). ``slots``: the slot
    indices to report in ``nme_per_keypoint``.

    Returns ``APK`` (paper Eq. 16: mean OKS, percent), ``NME`` (paper Eq. 17: the mean over
    ground truths of their mean error over labelled slots, a fraction) and ``nme_per_keypoint``
    (keypoint name -> mean error of that slot over the ground truths where it is labelled).
    Anything with nothing to average is -1.
    """
    labelled = ~np.isnan(errors)
    filled = np.where(labelled, errors, 0.0)
    per_gt = filled.sum(axis=1) / np.maximum(labelled.sum(axis=1), 1)
    per_slot = filled.sum(axis=0) / np.maximum(labelled.sum(axis=0), 1)
    return {
        "APK": 100.0 * float(oks.mean()) if len(oks) else -1.0,
        "NME": float(per_gt.mean()) if len(oks) else -1.0,
        "nme_per_keypoint": {
            schema.KEYPOINT_NAMES[s]: float(per_slot[s]) if labelled[:, s].any() else -1.0
            for s in slots
        },
    }


# --- picking point and keypoint layout ------------------------------------------

PICKING_POINT = schema.KEYPOINT_INDEX["picking_point"]


def picking_point_distances(
    pred_xy: np.ndarray, gt_keypoints: np.ndarray, owned: np.ndarray
) -> np.ndarray:
    """(P,) pixels: ``||p - g||`` of the picking point of each matched pair.

    Rows pair as in :func:`normalised_errors`; NaN where the ground truth's picking point is
    not labelled.
    """
    distance = np.linalg.norm(pred_xy[:, PICKING_POINT] - gt_keypoints[:, PICKING_POINT, :2],
                              axis=-1)
    return np.where(labelled_slots(gt_keypoints, owned)[:, PICKING_POINT], distance, np.nan)


def distance_summary(distances: np.ndarray) -> dict:
    """``median``, ``p90`` (linear interpolation), ``mean`` and ``count`` of the finite values
    of ``distances`` (N,), in their own unit; -1 and count 0 when there is none."""
    finite = distances[np.isfinite(distances)]
    if len(finite) == 0:
        return {"median": -1.0, "p90": -1.0, "mean": -1.0, "count": 0}
    return {"median": float(np.median(finite)), "p90": float(np.percentile(finite, 90)),
            "mean": float(finite.mean()), "count": int(len(finite))}


def relative_layout(xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(P, 6, 2) keypoints relative to their own box, in box units.

    ``xy``: (P, 6, 2) pixels; ``boxes``: (P, 4) xyxy pixels. Returns
    ``(xy - centre(box)) / sqrt(w * h)`` of each row's box.
    """
    centre = (boxes[:, None, :2] + boxes[:, None, 2:]) / 2.0
    size = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    return (xy - centre) / size[:, None, None]


def layout_spread(layout: np.ndarray) -> np.ndarray:
    """(6,) per slot: ``sqrt(trace(covariance))`` of the positions ``layout`` (P, 6, 2) over
    the rows where the slot is not NaN (population covariance); NaN for a slot with fewer than
    2 such rows."""
    labelled = ~np.isnan(layout[..., 0])
    counts = labelled.sum(axis=0)
    squares = np.where(labelled, ((layout - _slot_mean(layout)) ** 2).sum(axis=-1), 0.0)
    variance = squares.sum(axis=0) / np.maximum(counts, 1)
    return np.where(counts >= 2, np.sqrt(variance), np.nan)


def _slot_mean(layout: np.ndarray) -> np.ndarray:
    """(6, 2) mean position of each slot over the rows where it is not NaN (0 where none)."""
    labelled = ~np.isnan(layout[..., 0])
    total = np.where(labelled[..., None], layout, 0.0).sum(axis=0)
    return total / np.maximum(labelled.sum(axis=0), 1)[:, None]


def layout_summary(layout_true: np.ndarray, layout_pred: np.ndarray,
                   slots: tuple[int, ...]) -> dict:
    """Does the model follow each shoot's own layout, or predict one mean layout?

    ``layout_true`` and ``layout_pred``: (P, 6, 2) :func:`relative_layout` of the matched
    ground truths and their detections (each in its own box), NaN where the ground-truth slot
    is not labelled; ``slots``: the slot indices to report.

    Returns ``kpt_spread_per_keypoint`` (keypoint name -> predicted / true
    :func:`layout_spread`), ``kpt_spread_ratio`` (their mean over the slots where it is
    defined: 1 when the predictions vary from shoot to shoot as much as the shoots do, 0 for
    one fixed layout) and ``kpt_layout_r2`` (``1 - sum ||pred - true||^2 / sum ||true -
    mean_slot(true)||^2``, pooled over the slots with at least 2 instances: 1 is perfect, 0 no
    better than the mean layout, below 0 worse). A ratio needs at least 2 instances of its slot
    and a true spread above 0; anything undefined is -1.
    """
    true_spread, pred_spread = layout_spread(layout_true), layout_spread(layout_pred)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(true_spread > 0, pred_spread / true_spread, np.nan)
    defined = [float(ratios[s]) for s in slots if np.isfinite(ratios[s])]
    return {
        "kpt_spread_ratio": float(np.mean(defined)) if defined else -1.0,
        "kpt_spread_per_keypoint": {
            schema.KEYPOINT_NAMES[s]: float(ratios[s]) if np.isfinite(ratios[s]) else -1.0
            for s in slots
        },
        "kpt_layout_r2": _layout_r2(layout_true, layout_pred, np.isfinite(true_spread)),
    }


def _layout_r2(layout_true: np.ndarray, layout_pred: np.ndarray, slots: np.ndarray) -> float:
    """Pooled R^2 of the predicted layout over the ``slots`` (6,) bool; -1 when undefined."""
    if not slots.any():
        return -1.0
    true, pred = layout_true[:, slots], layout_pred[:, slots]
    labelled = ~np.isnan(true[..., 0])
    mean = _slot_mean(layout_true)[slots]
    total = float(np.where(labelled, ((true - mean) ** 2).sum(axis=-1), 0.0).sum())
    residual = float(np.where(labelled, ((pred - true) ** 2).sum(axis=-1), 0.0).sum())
    return 1.0 - residual / total if total > 0 else -1.0
