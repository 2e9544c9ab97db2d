"""Check the anchors against the dataset's boxes, and re-fit them when they do not cover them.

Tea shoots are tall and narrow, unlike the people the default anchors were fitted to. Before
training (docs/design.md section 5), the boxes are measured at the training image size, as the
loader letterboxes them, and the *best possible recall* (BPR) of the anchors is computed:
the fraction of boxes that at least one anchor can be assigned to, i.e. whose width and
height are both within a factor ``anchor_t`` of the anchor's (the rule of
:mod:`yolopc.losses.assigner`). When BPR is below 0.98, new anchors are fitted as YOLOv5 does:
k-means on the (whitened) box sizes, then a short seeded genetic evolution of the anchors that
maximises the mean best-anchor ratio over the boxes that clear the threshold. The new anchors
replace the old only if their BPR is higher. They are sorted by area and dealt out three per
level, smallest to the finest level (stride 8).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

BPR_THRESHOLD = 0.98
"""Re-fit the anchors when their best possible recall is below this."""

MIN_BOX_SIDE = 2.0
"""Boxes with both sides below this many pixels are left out of the fit (as YOLOv5 does)."""


class ResizedSource(Protocol):
    """What :func:`dataset_box_wh` needs: ``len``, ``imgsz`` and ``load_resized(i).shoots.boxes``
    (xyxy pixels of the image resized to ``imgsz`` on its longer side), as
    :class:`yolopc.data.dataset.TeaShootDataset` provides."""

    imgsz: int

    def __len__(self) -> int: ...

    def load_resized(self, index: int) -> Any: ...


def dataset_box_wh(dataset: ResizedSource) -> np.ndarray:
    """Width and height of every box in a dataset at its training image size.

    The dataset resizes each image so its longer side is ``imgsz`` before padding it to a
    square (the letterbox), so these are the sizes the network sees without augmentation.

    Returns:
        (N, 2) float64 (w, h) pixels.
    """
    sizes = [np.zeros((0, 2))]
    for index in range(len(dataset)):
        boxes = np.asarray(dataset.load_resized(index).shoots.boxes, np.float64).reshape(-1, 4)
        sizes.append(boxes[:, 2:] - boxes[:, :2])
    return np.concatenate(sizes)


def ratio_metric(anchors: np.ndarray, box_wh: np.ndarray) -> np.ndarray:
    """How well each anchor fits each box: ``min(r, 1 / r)`` over both sides, in [0, 1].

    Args:
        anchors: (K, 2) anchor (w, h), pixels.
        box_wh: (N, 2) box (w, h), pixels.

    Returns:
        (N, K): 1 for an anchor of exactly the box's size; a box and an anchor match in the
        assigner when this exceeds ``1 / anchor_t``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        r = box_wh[:, None] / anchors[None]
        fit = np.minimum(r, 1 / r).min(axis=2)
    return np.nan_to_num(fit, nan=0.0)


def best_possible_recall(
    anchors: np.ndarray | Tensor, box_wh: np.ndarray, anchor_t: float = 4.0
) -> float:
    """Fraction of boxes that some anchor matches under the ``anchor_t`` rule.

    Args:
        anchors: (..., 2) anchors (w, h) pixels, e.g. ``model.anchors`` (L, A, 2).
        box_wh: (N, 2) box (w, h) pixels at the training image size.
        anchor_t: the assigner's ratio threshold.

    Returns:
        BPR in [0, 1]; 1 for no boxes.
    """
    box_wh = np.asarray(box_wh, np.float64).reshape(-1, 2)
    if len(box_wh) == 0:
        return 1.0
    best = ratio_metric(_flat(anchors), box_wh).max(axis=1)
    return float((best > 1 / anchor_t).mean())


def fit_anchors(
    box_wh: np.ndarray,
    n: int = 12,
    anchor_t: float = 4.0,
    generations: int = 300,
    seed: int = 0,
) -> np.ndarray:
    """Fit ``n`` anchors to box sizes: k-means, then genetic evolution (as YOLOv5's autoanchor).

    Args:
        box_wh: (N, 2) box (w, h) pixels at the training image size; N >= 1.
        n: anchors to fit (levels times anchors per level).
        anchor_t: the assigner's ratio threshold.
        generations: evolution steps; each mutates all anchors a little and keeps the result if
            the fitness (mean over boxes of the best anchor's ratio metric, counting boxes below
            ``1 / anchor_t`` as 0) improves.
        seed: seeds both k-means and the evolution; the same inputs give the same anchors.

    Returns:
        (n, 2) anchors (w, h) pixels, sorted by area, smallest first.
    """
    box_wh = np.asarray(box_wh, np.float64).reshape(-1, 2)
    kept = box_wh[(box_wh >= MIN_BOX_SIDE).any(axis=1)]
    if len(kept) == 0:
        raise ValueError(f"no box has a side of {MIN_BOX_SIDE} pixels or more to fit anchors to")
    rng = np.random.default_rng(seed)
    scale = kept.std(axis=0)
    scale[scale == 0] = 1.0
    anchors = _kmeans(kept / scale, n, rng) * scale

    def fitness(k: np.ndarray) -> float:
        best = ratio_metric(k, kept).max(axis=1)
        return float((best * (best > 1 / anchor_t)).mean())

    best_fitness = fitness(anchors)
    mutation_prob, sigma = 0.9, 0.1
    for _ in range(generations):
        change = np.ones_like(anchors)
        while (change == 1).all():  # mutate until something changes
            mutate = rng.random(anchors.shape) < mutation_prob
            noise = mutate * rng.random() * rng.standard_normal(anchors.shape) * sigma
            change = (noise + 1).clip(0.3, 3.0)
        candidate = (anchors * change).clip(min=MIN_BOX_SIDE)
        candidate_fitness = fitness(candidate)
        if candidate_fitness > best_fitness:
            anchors, best_fitness = candidate, candidate_fitness
    return anchors[np.argsort(anchors.prod(axis=1))]


def check_anchors(
    anchors: np.ndarray | Tensor,
    dataset: ResizedSource,
    imgsz: int | None = None,
    anchor_t: float = 4.0,
    generations: int = 300,
    seed: int = 0,
    bpr_threshold: float = BPR_THRESHOLD,
) -> tuple[Tensor, dict[str, Any]]:
    """:func:`check_anchors_on_boxes` with the boxes of a training set.

    Args:
        anchors: (L, A, 2) current anchors (w, h) pixels.
        dataset: the training set; its boxes are measured at its ``imgsz``
            (:func:`dataset_box_wh`).
        imgsz: the training image size, if not the dataset's: the sizes are scaled to it.
        anchor_t, generations, seed: as in :func:`fit_anchors`.
    """
    box_wh = dataset_box_wh(dataset)
    if imgsz is not None:
        box_wh = box_wh * (imgsz / dataset.imgsz)
    return check_anchors_on_boxes(anchors, box_wh, anchor_t, generations, seed, bpr_threshold)


def check_anchors_on_boxes(
    anchors: np.ndarray | Tensor,
    box_wh: np.ndarray,
    anchor_t: float = 4.0,
    generations: int = 300,
    seed: int = 0,
    bpr_threshold: float = BPR_THRESHOLD,
) -> tuple[Tensor, dict[str, Any]]:
    """Keep the anchors if they cover the boxes (BPR >= ``bpr_threshold``), else fit new ones.

    A threshold above 1 always fits anchors to the boxes (kept unless their BPR is lower):
    with no pretrained weights to stay compatible with, there is no reason to keep anchors
    made for other data.

    Args:
        anchors: (L, A, 2) current anchors (w, h) pixels, levels from the finest (stride 8).
        box_wh: (N, 2) box (w, h) pixels at the training image size (:func:`dataset_box_wh`).
        anchor_t, generations, seed: as in :func:`fit_anchors`.

    Returns:
        ``(anchors, report)``: the anchors to train with, (L, A, 2) float32 pixels (the input
        when kept; sorted by area and split A per level when re-fitted), ready for
        ``YOLOPose.set_anchors``; and a report for the log with ``bpr_before``, ``bpr_after``
        (floats), ``refitted`` (bool) and ``message`` (str).
    """
    current = torch.as_tensor(anchors, dtype=torch.float32).cpu()
    box_wh = np.asarray(box_wh, np.float64).reshape(-1, 2)
    bpr = best_possible_recall(current, box_wh, anchor_t)
    report: dict[str, Any] = {"bpr_before": bpr, "bpr_after": bpr, "refitted": False}
    summary = f"best possible recall {bpr:.4f} at anchor_t {anchor_t:g} over {len(box_wh)} boxes"
    if bpr >= bpr_threshold:
        report["message"] = f"anchors fit the data: {summary}"
        return current.clone(), report

    if not (box_wh >= MIN_BOX_SIDE).any():
        report["message"] = f"{summary}; no box of {MIN_BOX_SIDE:g}+ pixels to fit, kept the old"
        return current.clone(), report
    fitted = fit_anchors(box_wh, current[..., 0].numel(), anchor_t, generations, seed)
    new_bpr = best_possible_recall(fitted, box_wh, anchor_t)
    if new_bpr < bpr or (new_bpr == bpr and bpr_threshold <= 1):
        report["message"] = f"{summary}; re-fitted anchors reach only {new_bpr:.4f}, kept the old"
        return current.clone(), report
    report.update(bpr_after=new_bpr, refitted=True)
    sizes = ", ".join(f"{w:.0f}x{h:.0f}" for w, h in fitted)
    report["message"] = f"{summary}; re-fitted anchors reach {new_bpr:.4f}: {sizes}"
    return torch.tensor(fitted, dtype=torch.float32).view_as(current), report


def _flat(anchors: np.ndarray | Tensor) -> np.ndarray:
    if isinstance(anchors, Tensor):
        anchors = anchors.detach().cpu().numpy()
    return np.asarray(anchors, np.float64).reshape(-1, 2)


def _kmeans(
    points: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 30
) -> np.ndarray:
    """Plain k-means with k-means++ seeding: (N, D) points -> (k, D) centres.

    With fewer distinct points than ``k``, some centres repeat a point; the evolution in
    :func:`fit_anchors` then moves them apart.
    """
    centres = [points[rng.integers(len(points))]]
    for _ in range(k - 1):
        distance = ((points[:, None] - np.array(centres)[None]) ** 2).sum(-1).min(axis=1)
        total = distance.sum()
        if total > 0:
            centres.append(points[rng.choice(len(points), p=distance / total)])
        else:
            centres.append(points[rng.integers(len(points))])
    centres = np.array(centres)
    for _ in range(iterations):
        nearest = ((points[:, None] - centres[None]) ** 2).sum(-1).argmin(axis=1)
        moved = np.array([points[nearest == i].mean(axis=0) if (nearest == i).any()
                          else centres[i] for i in range(k)])
        if np.allclose(moved, centres):
            break
        centres = moved
    return centres
