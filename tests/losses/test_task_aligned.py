"""Task-aligned assignment: each target keeps its best-aligned reachable predictions."""

from __future__ import annotations

import math

import torch
from assign_builders import GRIDS, NC, STRIDES, K, rows, zero_outputs

from yolopc.losses.criterion import PoseCriterion
from yolopc.losses.iou import bbox_iou
from yolopc.losses.task_aligned import task_aligned_assign
from yolopc.models.codec import decode_boxes

ANCHORS = torch.tensor([[[16.0, 16.0], [8.0, 24.0], [30.0, 30.0]],
                        [[16.0, 16.0], [32.0, 32.0], [40.0, 20.0]]])


def reference(raw, boxes, classes, batch_idx, topk, alpha=0.5, beta=6.0, anchor_t=4.0):
    """The same rules written out prediction by prediction: a cell is a candidate when the
    target's centre lies in the open range its decoded centre can reach, (g - 0.5, g + 1.5)."""
    scored = []  # (target, metric, iou, prediction)
    for t, box in enumerate(boxes.tolist()):
        for level, (x, stride) in enumerate(zip(raw, STRIDES)):
            cx, cy = (box[0] + box[2]) / 2 / stride, (box[1] + box[3]) / 2 / stride
            w, h = (box[2] - box[0]) / stride, (box[3] - box[1]) / stride
            for a, (aw, ah) in enumerate((ANCHORS[level] / stride).tolist()):
                if max(w / aw, aw / w, h / ah, ah / h) >= anchor_t:
                    continue
                for gy in range(x.shape[2]):
                    for gx in range(x.shape[3]):
                        if not (gx - 0.5 < cx < gx + 1.5 and gy - 0.5 < cy < gy + 1.5):
                            continue
                        b = int(batch_idx[t])
                        p = x[b, a, gy, gx]
                        decoded = decode_boxes(p[:4], torch.tensor([gx, gy]).float(),
                                               torch.tensor([aw, ah]), 1.0)
                        iou = float(bbox_iou(decoded[None], torch.tensor([box]) / stride)[0])
                        score = float(p[4].sigmoid() * p[5 + int(classes[t])].sigmoid())
                        scored.append((t, score ** alpha * max(iou, 0) ** beta, iou,
                                       (level, b, a, gy, gx)))
    chosen = {}
    for t in range(len(boxes)):
        best = sorted((s for s in scored if s[0] == t), key=lambda s: -s[1])[:topk]
        for _, _, iou, pred in best:
            if pred not in chosen or iou > chosen[pred][1]:
                chosen[pred] = (t, iou)
    return {(*pred, t) for pred, (t, _) in chosen.items()}


def test_the_assignment_matches_the_rules_written_out_on_random_predictions():
    generator = torch.Generator().manual_seed(0)
    raw = [torch.randn(2, 3, h, w, 5 + NC + 3 * K, generator=generator) for h, w in GRIDS]
    boxes = torch.tensor([[4.0, 6.0, 22.0, 30.0], [20.0, 20.0, 40.0, 36.0],
                          [30.0, 2.0, 62.0, 24.0], [8.0, 40.0, 20.0, 52.0],
                          [10.0, 10.0, 26.0, 26.0]])
    classes, batch_idx = torch.tensor([0, 1, 1, 0, 1]), torch.tensor([0, 0, 0, 1, 1])
    for topk in (1, 3, 10):
        found = task_aligned_assign(raw, boxes, classes, batch_idx, ANCHORS, STRIDES, NC,
                                    topk=topk)
        picked = rows(found)
        assert len(picked) == len(set(picked))
        assert set(picked) == reference(raw, boxes, classes, batch_idx, topk)
        per_target = torch.bincount(torch.tensor([r[-1] for r in picked]), minlength=5)
        assert per_target.max() <= topk and per_target.min() >= 1


def test_a_prediction_that_already_fits_and_is_confident_is_chosen_first():
    # a 16 x 16 box centred on cell (2, 2) of stride 8: anchor 0 there decodes to it exactly
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0]])
    raw = zero_outputs()
    raw[1][0, 1, 0, 0, 4] = 8.0  # a confident stride-16 prediction whose box is too large
    found = task_aligned_assign(raw, boxes, torch.tensor([0]), torch.tensor([0]), ANCHORS,
                                STRIDES, NC, topk=1)
    assert rows(found) == [(0, 0, 0, 2, 2, 0)]
    # every candidate: the centre (20, 20) px is mid-cell at stride 8 (2.5 cells), so only cell
    # (2, 2) reaches it there; at stride 16 (1.25 cells) the cell and its upper, left and
    # upper-left neighbours do
    found = task_aligned_assign(raw, boxes, torch.tensor([0]), torch.tensor([0]), ANCHORS,
                                STRIDES, NC, topk=100)
    cells = {(r[0], r[3], r[4]) for r in rows(found)}
    assert cells == {(0, 2, 2), (1, 0, 0), (1, 0, 1), (1, 1, 0), (1, 1, 1)}
    assert len(rows(found)) == 3 * len(cells)  # every anchor fits this box


def test_a_prediction_wanted_by_two_targets_learns_the_one_it_overlaps_most():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0], [13.0, 13.0, 31.0, 31.0]])
    raw = zero_outputs()
    found = task_aligned_assign(raw, boxes, torch.tensor([0, 1]), torch.tensor([0, 0]),
                                ANCHORS, STRIDES, NC, topk=100)
    owner = {r[:-1]: r[-1] for r in rows(found)}
    assert len(owner) == len(rows(found))  # one target per prediction
    assert owner[(0, 0, 0, 2, 2)] == 0  # decodes exactly to box 0


def test_images_do_not_share_predictions_and_an_empty_batch_assigns_nothing():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0], [12.0, 12.0, 28.0, 28.0]])
    found = task_aligned_assign(zero_outputs(2), boxes, torch.tensor([0, 1]),
                                torch.tensor([0, 1]), ANCHORS, STRIDES, NC)
    picked = rows(found)
    assert {r[-1] for r in picked} == {0, 1}
    for _level, image, *_, target in picked:
        assert image == target
    empty = task_aligned_assign(zero_outputs(), torch.zeros(0, 4),
                                torch.zeros(0, dtype=torch.long),
                                torch.zeros(0, dtype=torch.long), ANCHORS, STRIDES, NC)
    assert all(len(level.target) == 0 for level in empty)


def test_criterion_with_tal_trains_with_at_most_ten_positives_per_target():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0]])
    batch = {"batch_idx": torch.tensor([0]), "classes": torch.tensor([1]), "boxes": boxes,
             "keypoints": torch.cat((torch.full((1, K, 2), 20.0), torch.full((1, K, 1), 2.0)),
                                    -1)}
    raw = [x.requires_grad_() for x in zero_outputs()]
    criterion = PoseCriterion(anchors=ANCHORS, strides=STRIDES, assigner="tal")
    loss, items = criterion(raw, batch)
    loss.backward()
    assert torch.isfinite(loss) and raw[0].grad.abs().sum() > 0
    assert 1 <= sum(criterion.last_stats.values()) <= 10
    assert math.isfinite(float(items["box"]))
