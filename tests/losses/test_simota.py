"""SimOTA: each target keeps the candidates that predict it best, as many as its IoUs say."""

from __future__ import annotations

import torch
from assign_builders import GRIDS, NC, STRIDES, K, rows, zero_outputs

from yolopc.losses.assigner import assign_targets
from yolopc.losses.criterion import PoseCriterion
from yolopc.losses.simota import simota_assign

ANCHORS = torch.tensor([[[16.0, 16.0]] * 3, [[16.0, 16.0]] * 3])


def test_positives_follow_the_iou_of_the_candidates_and_are_a_subset_of_them():
    # a 16 x 16 box centred on cell (2, 2) of stride 8: that cell predicts it exactly (IoU 1);
    # every other candidate is off by 4 px or more
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0]])
    raw = zero_outputs()
    found = simota_assign(raw, boxes, torch.tensor([0]), torch.tensor([0]), ANCHORS, STRIDES, NC)
    candidates = set(rows(assign_targets(boxes, torch.tensor([0]), ANCHORS, STRIDES, GRIDS)))
    picked = rows(found)
    assert set(picked) <= candidates and len(picked) == len(set(picked))
    assert any(r[0] == 0 and r[3:5] == (2, 2) for r in picked)  # the exact cell, level 0
    # k = int(sum of the 10 best IoUs): the exact cell's 1.0 plus the partial overlaps
    assert 1 <= len(picked) < len(candidates)


def test_a_prediction_wanted_by_two_targets_learns_the_one_it_predicts_best():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0], [12.0, 12.0, 28.0, 28.0]])
    classes = torch.tensor([0, 1])
    raw = zero_outputs()
    for x in raw:
        x[..., 5] = -6.0  # every prediction says class 1, not class 0
        x[..., 6] = 6.0
    found = simota_assign(raw, boxes, classes, torch.tensor([0, 0]), ANCHORS, STRIDES, NC)
    picked = rows(found)
    assert picked and {r[-1] for r in picked} == {1}
    assert len({r[:-1] for r in picked}) == len(picked)  # one target per prediction


def test_images_do_not_share_candidates_and_an_empty_batch_assigns_nothing():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0], [30.0, 30.0, 46.0, 46.0]])
    found = simota_assign(zero_outputs(2), boxes, torch.tensor([0, 1]), torch.tensor([0, 1]),
                          ANCHORS, STRIDES, NC)
    for _level, image, *_, target in rows(found):
        assert image == target
    empty = simota_assign(zero_outputs(), torch.zeros(0, 4), torch.zeros(0, dtype=torch.long),
                          torch.zeros(0, dtype=torch.long), ANCHORS, STRIDES, NC)
    assert all(len(level.target) == 0 for level in empty)


def test_criterion_with_simota_trains_and_reports_fewer_positives_than_static():
    boxes = torch.tensor([[12.0, 12.0, 28.0, 28.0]])
    batch = {"batch_idx": torch.tensor([0]), "classes": torch.tensor([1]), "boxes": boxes,
             "keypoints": torch.cat((torch.full((1, K, 2), 20.0), torch.full((1, K, 1), 2.0)),
                                    -1)}
    positives = {}
    for assigner in ("static", "simota"):
        raw = [x.requires_grad_() for x in zero_outputs()]
        criterion = PoseCriterion(anchors=ANCHORS, strides=STRIDES, assigner=assigner)
        loss, _ = criterion(raw, batch)
        loss.backward()
        assert torch.isfinite(loss) and raw[0].grad.abs().sum() > 0
        positives[assigner] = sum(criterion.last_stats.values())
    assert positives["simota"] < positives["static"]
