"""PoseCriterion: what each term learns from, class-aware keypoints, and that it can be learnt."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from yolopc import schema
from yolopc.losses.assigner import assign_targets
from yolopc.losses.config import YOLOV7_LOSS, LossConfig
from yolopc.losses.criterion import PoseCriterion, default_balance
from yolopc.losses.iou import bbox_iou
from yolopc.models.codec import LOGIT, PoseCodec, decode_boxes
from yolopc.models.yolo_pose import YOLOPose, preset

STRIDES = (8, 16, 32, 64)
ANCHORS = torch.tensor([
    [[8.0, 16.0], [12.0, 24.0], [16.0, 32.0]],
    [[20.0, 40.0], [28.0, 56.0], [32.0, 64.0]],
    [[48.0, 96.0], [64.0, 128.0], [96.0, 96.0]],
    [[128.0, 128.0], [160.0, 200.0], [200.0, 256.0]],
])
SIZE = 128  # input side, pixels
GRIDS = [(SIZE // s, SIZE // s) for s in STRIDES]  # 16, 8, 4, 2
NO = 5 + schema.NUM_CLASSES + 3 * schema.NUM_KEYPOINTS
BUD1, BUD2 = schema.CLASS_IDS["Bud1"], schema.CLASS_IDS["Bud2"]
LEAF2 = [schema.KEYPOINT_INDEX["leaf2_top"], schema.KEYPOINT_INDEX["leaf2_base"]]


def make_criterion(anchors: torch.Tensor = ANCHORS, **options: object) -> PoseCriterion:
    """YOLOv7-pose's loss (no L1 term, CIoU objectness targets), ``options`` replacing it."""
    return PoseCriterion(anchors=anchors, strides=STRIDES, loss=YOLOV7_LOSS, **options)


def kx(slot: int) -> int:
    """Channel of keypoint ``slot``'s raw x; y and confidence follow it."""
    return 5 + schema.NUM_CLASSES + 3 * slot


def spread_keypoints(box: list[float], visibility: list[int]) -> torch.Tensor:
    """(6, 3) keypoints spread down the box's middle, with the given visibilities; absent
    (visibility 0) slots all zero, as the loader gives them."""
    x1, y1, x2, y2 = box
    kpts = torch.zeros(schema.NUM_KEYPOINTS, 3)
    for slot, v in enumerate(visibility):
        if v:
            kpts[slot] = torch.tensor([x1 + (x2 - x1) * (0.3 + 0.08 * slot),
                                       y1 + (y2 - y1) * (0.1 + 0.15 * slot), float(v)])
    return kpts


def make_batch(*shoots: tuple[int, int, list[float], list[int]]) -> dict:
    """A loader-style batch from (image, class, xyxy box, visibilities) tuples."""
    return {
        "batch_idx": torch.tensor([s[0] for s in shoots], dtype=torch.long),
        "classes": torch.tensor([s[1] for s in shoots], dtype=torch.long),
        "boxes": torch.tensor([s[2] for s in shoots]),
        "keypoints": torch.stack([spread_keypoints(s[2], s[3]) for s in shoots]),
    }


def two_shoots() -> dict:
    """A Bud2 with all six keypoints in image 0 and a Bud1 with its four in image 1."""
    return make_batch(
        (0, BUD2, [30.0, 20.0, 50.0, 70.0], [2, 2, 2, 1, 2, 2]),
        (1, BUD1, [70.0, 60.0, 90.0, 100.0], [2, 2, 0, 2, 0, 2]),
    )


def random_raw(batch_size: int = 2, seed: int = 0, requires_grad: bool = False
               ) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(batch_size, 3, SIZE // s, SIZE // s, NO, generator=generator)
            .requires_grad_(requires_grad) for s in STRIDES]


def assign(batch: dict) -> list:
    return assign_targets(batch["boxes"], batch["batch_idx"], ANCHORS, STRIDES, GRIDS)


def assigned_mask(batch: dict) -> list[torch.Tensor]:
    """Per level, (B, A, H, W) True at every prediction the assigner gives a target."""
    found = assign(batch)
    masks = []
    for level, f in enumerate(found):
        n = SIZE // STRIDES[level]
        mask = torch.zeros(2, 3, n, n, dtype=torch.bool)
        mask[f.image, f.anchor, f.grid_y, f.grid_x] = True
        masks.append(mask)
    return masks


def perfect_raw(batch: dict) -> list[torch.Tensor]:
    """Raw outputs that decode to the targets at every assigned prediction, and have very
    negative objectness everywhere else."""
    codec = PoseCodec(STRIDES, ANCHORS)
    raw = [torch.zeros(2, 3, SIZE // s, SIZE // s, NO) for s in STRIDES]
    for x in raw:
        x[..., 4] = -LOGIT
    found = assign(batch)
    for level, f in enumerate(found):
        t = f.target
        raw[level][f.image, f.anchor, f.grid_y, f.grid_x] = codec.encode(
            batch["boxes"][t], batch["keypoints"][t], batch["classes"][t],
            torch.full_like(t, level), f.anchor, f.grid_x, f.grid_y,
        )
    return raw


def test_loss_on_random_outputs_is_finite_and_positive() -> None:
    total, items = make_criterion()(random_raw(), two_shoots())
    assert total.ndim == 0 and torch.isfinite(total) and total > 0
    assert set(items) == {"box", "obj", "cls", "kpt", "kpt_vis"}
    for value in items.values():
        assert torch.isfinite(value) and value > 0 and not value.requires_grad
    # YOLOv5 / YOLOv7 scale the sum of the weighted terms by the batch size
    assert total.item() == pytest.approx(2 * sum(v.item() for v in items.values()), rel=1e-5)


def test_box_and_keypoint_terms_reach_only_assigned_predictions() -> None:
    batch = two_shoots()
    raw = random_raw(requires_grad=True)
    criterion = make_criterion(obj_weight=0, cls_weight=0, kpt_vis_weight=0)
    total, _ = criterion(raw, batch)
    total.backward()
    xy_channels = [c for slot in range(schema.NUM_KEYPOINTS) for c in (kx(slot), kx(slot) + 1)]
    learnt = [0, 1, 2, 3, *xy_channels]
    others = [c for c in range(NO) if c not in learnt]
    for x, mask in zip(raw, assigned_mask(batch)):
        grad = x.grad
        assert (grad[~mask] == 0).all()  # nothing outside the assigned predictions
        assert (grad[..., others] == 0).all()  # and nothing but box and keypoint x, y
        if mask.any():
            assert (grad[mask][:, :4] != 0).all(dim=1).any()
            assert (grad[mask][:, xy_channels] != 0).any()


def test_perfect_outputs_give_near_zero_loss() -> None:
    batch = two_shoots()
    _, items = make_criterion()(perfect_raw(batch), batch)
    for name in ("box", "kpt", "cls", "kpt_vis", "obj"):
        assert items[name] < 1e-3, name
    _, noisy = make_criterion()(random_raw(), batch)
    for name in ("box", "kpt", "cls"):
        assert noisy[name] > 100 * items[name]


def test_bud1_second_leaf_slots_learn_nothing() -> None:
    # Even labelled by mistake, a Bud1's leaf2 slots are absent: no OKS, no visibility loss.
    batch = make_batch((0, BUD1, [30.0, 20.0, 50.0, 70.0], [2, 2, 2, 2, 2, 2]))
    raw = random_raw(requires_grad=True)
    total, _ = make_criterion()(raw, batch)
    total.backward()
    leaf2_channels = [kx(s) + c for s in LEAF2 for c in range(3)]
    for x in raw:
        assert (x.grad[..., leaf2_channels] == 0).all()
    owned_channels = [kx(s) + c for s in (0, 1, 3, 5) for c in range(3)]
    assert any((x.grad[..., owned_channels] != 0).any() for x in raw)


def test_unlabelled_slot_gets_no_oks_loss_but_learns_to_be_invisible() -> None:
    leaf1_top = schema.KEYPOINT_INDEX["leaf1_top"]
    visibility = [2, 0, 2, 2, 2, 2]  # a Bud2 whose leaf1_top was not labelled
    batch = make_batch((0, BUD2, [30.0, 20.0, 50.0, 70.0], visibility))
    raw = [x.clone() for x in random_raw()]
    for x in raw:
        x[..., kx(leaf1_top) + 2] = 0.0  # confidence logit 0: sigmoid 0.5
        x[..., kx(0) + 2] = 0.0
    raw = [x.requires_grad_() for x in raw]
    criterion = make_criterion()
    total, items = criterion(raw, batch)
    total.backward()
    mask = assigned_mask(batch)
    for x, m in zip(raw, mask):
        assert (x.grad[..., [kx(leaf1_top), kx(leaf1_top) + 1]] == 0).all()
        # BCE towards 0: d/dlogit = sigmoid(0) - 0 > 0 for the unlabelled slot ...
        assert (x.grad[m][:, kx(leaf1_top) + 2] > 0).all()
        # ... and sigmoid(0) - 1 < 0 for a labelled one
        assert (x.grad[m][:, kx(0) + 2] < 0).all()
    # Wherever the unlabelled slot's coordinates are, the OKS loss is the same.
    moved = {k: v.clone() for k, v in batch.items()}
    moved["keypoints"][0, leaf1_top] = torch.tensor([3.0, 120.0, 0.0])
    _, moved_items = criterion([x.detach() for x in raw], moved)
    assert moved_items["kpt"] == items["kpt"]


def test_oks_and_l1_terms_by_hand() -> None:
    # One Bud2, 20 x 50 px. Perfect outputs, then every keypoint moved 1 cell right (raw kx
    # + 0.5, as x = (kx * 2 - 0.5 + grid) * stride). At a level of stride s, in cells:
    # d^2 = 1, box area A = (20 / s) (50 / s), so each labelled slot's OKS loss is
    # 1 - exp(-1 / (2 A (2 sigma)^2)) and its L1 term |dx| / sqrt(A) = s / sqrt(20 * 50).
    box = [30.0, 20.0, 50.0, 70.0]
    batch = make_batch((0, BUD2, box, [2] * 6))
    raw = perfect_raw(batch)
    for x in raw:
        for slot in range(schema.NUM_KEYPOINTS):
            x[..., kx(slot)] += 0.5
    criterion = make_criterion(kpt_l1_weight=0.01)
    _, items = criterion(raw, batch)
    sigma = schema.DEFAULT_KPT_LOSS_SIGMAS[0]
    levels = [lv for lv, m in enumerate(assigned_mask(batch)) if m.any()]
    assert levels  # the box is assigned somewhere
    oks_loss, l1 = 0.0, 0.0
    for level in levels:
        s = STRIDES[level]
        area = (20 / s) * (50 / s)
        oks_loss += 1 - math.exp(-1 / (2 * area * (2 * sigma) ** 2))
        l1 += s / math.sqrt(20 * 50)
    assert items["kpt"].item() == pytest.approx(0.10 * oks_loss, rel=1e-4)
    assert items["kpt_l1"].item() == pytest.approx(0.01 * l1, rel=1e-4)
    assert "kpt_l1" not in make_criterion()(raw, batch)[1]


@pytest.mark.parametrize("kind", ["ciou", "eiou"])
def test_box_loss_uses_the_chosen_similarity(kind: str) -> None:
    batch = two_shoots()
    raw = random_raw(seed=1)
    _, items = make_criterion(box_loss=kind)(raw, batch)
    expected = 0.0
    found = assign(batch)
    for level, f in enumerate(found):
        if len(f.target):
            pred = raw[level][f.image, f.anchor, f.grid_y, f.grid_x]
            grid = torch.stack((f.grid_x, f.grid_y), dim=-1).float()
            boxes = decode_boxes(pred[:, :4], grid, f.anchor_wh, 1.0)
            target = batch["boxes"][f.target] / STRIDES[level]
            expected += (1 - bbox_iou(boxes, target, kind)).mean().item()
    assert items["box"].item() == pytest.approx(0.05 * expected, rel=1e-5)
    other = {"ciou": "eiou", "eiou": "ciou"}[kind]
    _, other_items = make_criterion(box_loss=other)(raw, batch)
    assert other_items["box"] != items["box"]


def test_model_gives_anchors_strides_and_box_loss() -> None:
    model = SimpleNamespace(
        anchors=ANCHORS.clone(), strides=torch.tensor(STRIDES, dtype=torch.float32),
        config=SimpleNamespace(num_classes=2, num_keypoints=6, box_loss="eiou"),
    )
    criterion = PoseCriterion(model, anchor_t=3.0)
    assert criterion.box_loss == "eiou" and criterion.anchor_t == 3.0
    assert criterion.strides == list(map(float, STRIDES))
    assert criterion.balance == [4.0, 1.0, 0.25, 0.06] == default_balance(4)
    assert PoseCriterion(model, box_loss="ciou").box_loss == "ciou"
    model.anchors = ANCHORS * 2  # a new buffer, as after set_anchors or .to(device)
    assert torch.equal(criterion.anchors, ANCHORS * 2)
    with pytest.raises(ValueError, match="either a model"):
        PoseCriterion(model, anchors=ANCHORS, strides=STRIDES)
    with pytest.raises(ValueError, match="either a model"):
        PoseCriterion(anchors=ANCHORS)


def test_criterion_trains_the_real_network() -> None:
    model = YOLOPose(preset("yolo-pc-n"))
    criterion = PoseCriterion(model)
    assert criterion.box_loss == "eiou"
    total, items = criterion(model(torch.rand(2, 3, SIZE, SIZE)), two_shoots())
    total.backward()
    assert torch.isfinite(total) and set(items) == {"box", "obj", "cls", "kpt", "kpt_vis",
                                                     "kpt_l1"}
    assert all(p.grad is not None for p in model.parameters())


def test_one_set_of_loss_defaults_from_training_settings_to_the_criterion() -> None:
    """The criterion built without settings, the training defaults and YOLOv7's recipe agree
    with LossConfig: nothing keeps a second copy of a gain."""
    from yolopc.config import RECIPES, TrainConfig

    model = YOLOPose(preset("yolo-pc-n"))
    assert TrainConfig().loss == LossConfig() == PoseCriterion(model).loss
    assert TrainConfig().with_overrides(["recipe=yolov7"]).loss == YOLOV7_LOSS
    assert all(getattr(YOLOV7_LOSS, key) == value for key, value in RECIPES["yolov7"].items()
               if hasattr(YOLOV7_LOSS, key))
    gains = PoseCriterion(model, TrainConfig(box_weight=0.2).loss).gains
    assert gains["box"] == 0.2 and gains["kpt_l1"] == LossConfig().kpt_l1_weight
    assert "kpt_l1" not in PoseCriterion(model, kpt_l1_weight=0).gains
    with pytest.raises(TypeError, match="unknown loss settings"):
        PoseCriterion(model, box_gain=1.0)


def test_batch_without_targets_learns_only_objectness() -> None:
    empty = make_batch((0, BUD2, [0.0, 0.0, 1.0, 1.0], [0] * 6))
    empty = {k: v[:0] for k, v in empty.items()}
    raw = random_raw(requires_grad=True)
    total, items = make_criterion()(raw, empty)
    total.backward()
    assert items["obj"] > 0
    assert all(items[name] == 0 for name in ("box", "cls", "kpt", "kpt_vis"))
    for x in raw:
        assert (x.grad[..., 4] != 0).all() and (x.grad[..., 5:] == 0).all()


def test_bf16_autocast_computes_in_float32() -> None:
    batch = two_shoots()
    raw = [x.bfloat16() for x in random_raw()]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        total, items = make_criterion()(raw, batch)
    reference, _ = make_criterion()([x.float() for x in raw], batch)
    assert total.dtype == torch.float32 and torch.isfinite(total)
    assert total.item() == pytest.approx(reference.item(), rel=1e-5)
    assert all(v.dtype == torch.float32 for v in items.values())


def optimise(raw: list[torch.Tensor], criterion: PoseCriterion, batch: dict, steps: int = 100
             ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Adam on the raw outputs themselves; the items before and after."""
    raw = [x.clone().requires_grad_() for x in raw]
    optimizer = torch.optim.Adam(raw, lr=0.05)
    first = criterion(raw, batch)[1]
    for _ in range(steps):
        total, _ = criterion(raw, batch)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    return first, criterion(raw, batch)[1]


def test_a_learnable_output_drives_the_loss_down() -> None:
    batch = two_shoots()
    raw = [0.1 * x for x in random_raw()]  # near zero, as a freshly initialised head
    first, last = optimise(raw, make_criterion(box_loss="eiou"), batch)
    assert sum(last.values()) < 0.1 * sum(first.values())
    for name in ("box", "obj", "cls", "kpt", "kpt_vis"):
        assert last[name] < 0.25 * first[name], name


def test_l1_term_pulls_keypoints_the_oks_loss_has_given_up_on() -> None:
    # Every keypoint predicted 10 cells to the right (raw kx + 5): d^2 / A is so large that
    # exp(-d^2 / (2 A (2 sigma)^2)) and its gradient vanish, while |dx| / sqrt(A) still pulls.
    batch = two_shoots()
    raw = perfect_raw(batch)
    for x in raw:
        x[..., [kx(slot) for slot in range(schema.NUM_KEYPOINTS)]] += 5.0
    only_keypoints = {"box_weight": 0, "obj_weight": 0, "cls_weight": 0, "kpt_vis_weight": 0}
    gradients = {}
    for l1_weight in (0.0, 0.01):
        leaves = [x.clone().requires_grad_() for x in raw]
        total, _ = make_criterion(kpt_l1_weight=l1_weight, **only_keypoints)(leaves, batch)
        total.backward()
        gradients[l1_weight] = max(x.grad[..., kx(0)].abs().max().item() for x in leaves)
    assert gradients[0.0] < 1e-6
    assert gradients[0.01] > 1e-3


def test_rejects_wrong_shapes_and_names() -> None:
    with pytest.raises(ValueError, match="box_loss"):
        make_criterion(box_loss="l1")
    with pytest.raises(ValueError, match="anchors"):
        make_criterion(anchors=ANCHORS[:3])
    with pytest.raises(ValueError, match="sigmas"):
        make_criterion(kpt_loss_sigmas=(0.1,) * 4)
    with pytest.raises(ValueError, match="levels"):
        make_criterion()(random_raw()[:3], two_shoots())


def test_objectness_target_is_the_plain_iou_when_asked_and_the_box_similarity_by_default():
    """EIoU goes negative for a poor box where IoU does not: with obj_target=iou an assigned
    prediction still learns a positive objectness."""
    anchors = torch.tensor([[[16.0, 16.0]] * 3])
    raw = [torch.zeros(1, 3, 8, 8, 25)]
    raw[0][..., 2:4] = 1.5  # every box 2.7x the anchor's side: IoU ~0.14, EIoU < 0
    raw[0][..., 4] = -3.0  # low objectness everywhere
    batch = {"batch_idx": torch.tensor([0]), "classes": torch.tensor([0]),
             "boxes": torch.tensor([[12.0, 12.0, 28.0, 28.0]]),
             "keypoints": torch.zeros(1, 6, 3)}
    targets = {}
    for obj_target in ("box", "iou"):
        criterion = PoseCriterion(anchors=anchors, strides=(8,), box_loss="eiou",
                                  obj_target=obj_target, balance=[1.0])
        _, items = criterion(raw, batch)
        targets[obj_target] = float(items["obj"])
    # a positive target raises the BCE against the (low) predicted objectness
    assert targets["iou"] > targets["box"]
    with pytest.raises(ValueError, match="obj_target"):
        PoseCriterion(anchors=anchors, strides=(8,), obj_target="giou", balance=[1.0])
