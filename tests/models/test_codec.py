"""The codec between the head's raw output and boxes, scores and keypoints."""

import math

import pytest
import torch

from yolopc.models.codec import LOGIT, PoseCodec, make_grid

STRIDES = (8, 16, 32, 64)
ANCHORS = torch.tensor(
    [
        [[19, 27], [44, 40], [38, 94]],
        [[96, 68], [86, 152], [180, 137]],
        [[140, 301], [303, 264], [238, 542]],
        [[436, 615], [739, 380], [925, 792]],
    ],
    dtype=torch.float32,
)
NO = 4 + 1 + 2 + 3 * 6


def codec() -> PoseCodec:
    return PoseCodec(STRIDES, ANCHORS)


def zeros(batch: int, height: int, width: int, dtype=torch.float32) -> list[torch.Tensor]:
    return [torch.zeros(batch, 3, height // s, width // s, NO, dtype=dtype) for s in STRIDES]


def randn(batch: int, height: int, width: int) -> list[torch.Tensor]:
    return [torch.randn(batch, 3, height // s, width // s, NO) for s in STRIDES]


def random_targets(height: int, width: int, dtype: torch.dtype, per_anchor: int = 6) -> dict:
    """Targets spread over every level and anchor, each in its own cell, all within reach."""
    rows = {key: [] for key in ("boxes", "level", "anchor", "grid_x", "grid_y")}
    for level, stride in enumerate(STRIDES):
        h, w = height // stride, width // stride
        for anchor in range(3):
            cells = torch.randperm(h * w)[: min(per_anchor, h * w)]
            gy, gx = cells // w, cells % w
            offset = torch.empty(len(cells), 2, dtype=dtype).uniform_(-0.45, 1.45)
            ratio = torch.empty(len(cells), 2, dtype=dtype).uniform_(0.05, 3.9)
            centre = (torch.stack((gx, gy), -1).to(dtype) + offset) * stride
            size = ratio * ANCHORS[level, anchor].to(dtype)
            rows["boxes"].append(torch.cat((centre - size / 2, centre + size / 2), -1))
            rows["level"].append(torch.full_like(gx, level))
            rows["anchor"].append(torch.full_like(gx, anchor))
            rows["grid_x"].append(gx)
            rows["grid_y"].append(gy)
    targets = {key: torch.cat(values) for key, values in rows.items()}
    m = len(targets["boxes"])
    scale = torch.tensor([width, height], dtype=dtype)
    xy = (torch.rand(m, 6, 2, dtype=dtype) * 1.4 - 0.2) * scale  # some outside the image
    visibility = torch.randint(0, 3, (m, 6, 1)).to(dtype)
    targets["keypoints"] = torch.cat((xy, visibility), -1)
    targets["labels"] = torch.randint(0, 2, (m,))
    return targets


def prediction_index(decoded: dict, targets: dict) -> torch.Tensor:
    """Flat index of the prediction at each target's (level, anchor, cell)."""
    keys = ("level", "anchor", "grid_y", "grid_x")
    where = tuple(decoded[key] for key in keys)
    lookup = torch.full([int(i.max()) + 1 for i in where], -1, dtype=torch.long)
    lookup[where] = torch.arange(len(where[0]))
    return lookup[tuple(targets[key] for key in keys)]


def test_make_grid_puts_the_column_first():
    grid = make_grid(2, 3)
    assert grid.shape == (2, 3, 2)
    assert grid[1, 2].tolist() == [2.0, 1.0]


@pytest.mark.parametrize("height, width", [(640, 640), (384, 512)])
def test_encode_then_decode_returns_the_targets(height, width):
    torch.manual_seed(0)
    targets = random_targets(height, width, torch.float64)
    pose = codec()
    encoded = pose.encode(**targets)
    assert encoded.shape == (len(targets["boxes"]), NO)
    raw = zeros(2, height, width, torch.float64)
    for level in range(4):
        at = targets["level"] == level
        cell = (targets["anchor"][at], targets["grid_y"][at], targets["grid_x"][at])
        raw[level][1][cell] = encoded[at]
    decoded = pose.decode(raw)
    n = prediction_index(decoded, targets)
    assert (n >= 0).all()

    torch.testing.assert_close(decoded["boxes"][1, n], targets["boxes"], rtol=0, atol=1e-4)
    keypoints = decoded["keypoints"][1, n]
    torch.testing.assert_close(keypoints[..., :2], targets["keypoints"][..., :2], rtol=0, atol=1e-4)
    labelled = targets["keypoints"][..., 2] > 0
    assert (keypoints[..., 2][labelled] > 0.9999).all()
    assert (keypoints[..., 2][~labelled] < 1e-4).all()
    assert (decoded["objectness"][1, n] > 0.9999).all()
    assert torch.equal(decoded["class_scores"][1, n].argmax(-1), targets["labels"])


def test_a_hand_worked_raw_vector_decodes_to_its_numbers():
    # Level 1 (stride 16), anchor 2 (180 x 137 px), cell row 2, column 3, on a 128 x 128 input.
    raw = zeros(1, 128, 128)
    vector = raw[1][0, 2, 2, 3]
    ln3 = math.log(3.0)  # sigmoid(ln 3) = 0.75, sigmoid(-ln 3) = 0.25
    vector[:4] = torch.tensor([0.0, ln3, 0.0, ln3])
    vector[5:7] = torch.tensor([ln3, -ln3])
    vector[7:10] = torch.tensor([3.0, -1.0, 0.0])
    decoded = codec().decode(raw)
    # Level 0 holds 3 * 16 * 16 = 768 predictions; then anchor 2 * 8 * 8 + row 2 * 8 + column 3.
    n = 768 + 2 * 64 + 2 * 8 + 3
    assert (decoded["level"][n], decoded["anchor"][n]) == (1, 2)
    assert (decoded["grid_x"][n], decoded["grid_y"][n]) == (3, 2)
    # cx = (0.5 * 2 - 0.5 + 3) * 16 = 56;  cy = (0.75 * 2 - 0.5 + 2) * 16 = 48
    # w = (0.5 * 2) ** 2 * 180 = 180;      h = (0.75 * 2) ** 2 * 137 = 308.25
    # x1, x2 = 56 -+ 90 = -34, 146;        y1, y2 = 48 -+ 154.125 = -106.125, 202.125
    assert decoded["boxes"][0, n].tolist() == pytest.approx([-34.0, -106.125, 146.0, 202.125])
    assert decoded["objectness"][0, n].item() == pytest.approx(0.5)
    assert decoded["class_scores"][0, n].tolist() == pytest.approx([0.75, 0.25])
    # keypoint 0: x = (3 * 2 - 0.5 + 3) * 16 = 136;  y = (-1 * 2 - 0.5 + 2) * 16 = -8;  conf 0.5
    # the others (raw 0): x = (-0.5 + 3) * 16 = 40;  y = (-0.5 + 2) * 16 = 24;  conf 0.5
    keypoints = decoded["keypoints"][0, n]
    assert keypoints[0].tolist() == pytest.approx([136.0, -8.0, 0.5])
    torch.testing.assert_close(keypoints[1:], torch.tensor([[40.0, 24.0, 0.5]] * 5))


def test_keypoint_offsets_have_no_sigmoid():
    raw = zeros(1, 64, 64)
    raw[0][0, 0, 0, 0, 7:9] = torch.tensor([3.0, -3.0])  # level 0 (stride 8), cell (0, 0)
    x, y, _ = codec().decode(raw)["keypoints"][0, 0, 0].tolist()
    assert x == pytest.approx((3.0 * 2 - 0.5) * 8)  # 5.5 cells from the grid origin
    assert y == pytest.approx((-3.0 * 2 - 0.5) * 8)
    assert x > 1.5 * 8  # beyond sigmoid(kx) * 2 - 0.5 < 1.5 cells


def test_flat_indices_point_at_the_raw_element_behind_each_prediction():
    torch.manual_seed(1)
    raw = randn(2, 192, 320)
    decoded = codec().decode(raw)
    level, anchor, gx, gy = (decoded[k] for k in ("level", "anchor", "grid_x", "grid_y"))
    assert len(level) == sum(3 * r.shape[2] * r.shape[3] for r in raw)
    order = ((level * 3 + anchor) * 1000 + gy) * 1000 + gx  # level, anchor, row, column
    assert (order.diff() > 0).all()
    for i, stride in enumerate(STRIDES):
        at = level == i
        r = raw[i][:, anchor[at], gy[at], gx[at]]  # (B, n_i, NO)
        grid = torch.stack((gx[at], gy[at]), -1).float()
        centre = (r[..., :2].sigmoid() * 2 - 0.5 + grid) * stride
        boxes = decoded["boxes"][:, at]
        torch.testing.assert_close((boxes[..., :2] + boxes[..., 2:]) / 2, centre, atol=1e-4, rtol=0)
        torch.testing.assert_close(decoded["objectness"][:, at], r[..., 4].sigmoid())
        torch.testing.assert_close(decoded["class_scores"][:, at], r[..., 5:7].sigmoid())
        keypoints = decoded["keypoints"][:, at]
        kx = (r[..., 7::3] * 2 - 0.5 + gx[at, None]) * stride
        torch.testing.assert_close(keypoints[..., 0], kx)
        torch.testing.assert_close(keypoints[..., 2], r[..., 9::3].sigmoid())


def one_target(box: list[float]) -> dict:
    """Two targets at level 0 (stride 8), anchor 0 (19 x 27 px), cell (x=4, y=4): a fine one
    (a box of the anchor's size centred in the cell) and ``box``."""
    return {
        "boxes": torch.tensor([[26.5, 22.5, 45.5, 49.5], box]),
        "keypoints": torch.zeros(2, 6, 3),
        "labels": torch.tensor([0, 1]),
        "level": torch.tensor([0, 0]),
        "anchor": torch.tensor([0, 0]),
        "grid_x": torch.tensor([4, 4]),
        "grid_y": torch.tensor([4, 4]),
    }


@pytest.mark.parametrize(
    "box",
    [
        [36 - 4.5 * 19 / 2, 22.5, 36 + 4.5 * 19 / 2, 49.5],  # 4.5 anchors wide
        [26.5 + 16, 22.5, 45.5 + 16, 49.5],  # centre 2.5 cells right of the cell's corner
        [36.0, 22.5, 36.0, 49.5],  # zero width
    ],
)
def test_encode_refuses_a_box_out_of_its_anchors_reach(box):
    with pytest.raises(ValueError, match="target 1 cannot be reached"):
        codec().encode(**one_target(box))


def test_encode_clamps_an_oversized_box_when_asked():
    pose = codec()
    encoded = pose.encode(**one_target([36 - 4.5 * 19 / 2, 22.5, 36 + 4.5 * 19 / 2, 49.5]),
                          clamp=True)
    assert encoded[:, :4].abs().max() <= LOGIT + 1e-4
    raw = zeros(1, 64, 64)
    raw[0][0, 0, 4, 4] = encoded[1]
    x1, _, x2, _ = pose.decode(raw)["boxes"][0, 4 * 8 + 4].tolist()
    assert (x1 + x2) / 2 == pytest.approx(36.0)
    assert (x2 - x1) / 19 == pytest.approx(4.0, abs=1e-3)  # the widest a box can reach


@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_decode_traced_at_one_size_runs_at_another():
    pose = codec()
    traced = torch.jit.trace(
        lambda *raw: pose.decode(list(raw)), tuple(randn(2, 128, 128)), strict=False
    )
    other = randn(3, 192, 320)
    expected, got = pose.decode(other), traced(*other)
    assert got.keys() == expected.keys()
    for key in expected:
        torch.testing.assert_close(got[key], expected[key], rtol=0, atol=0)



def rows_of(decoded: dict) -> torch.Tensor:
    """decode's fields as the (B, N, NO) rows of the export layout."""
    return torch.cat(
        (decoded["boxes"], decoded["objectness"].unsqueeze(-1), decoded["class_scores"],
         decoded["keypoints"].flatten(2)),
        dim=-1,
    )


@pytest.mark.parametrize("num_classes,num_keypoints", [(2, 6), (1, 4)])
def test_decode_rows_gives_decodes_numbers(num_classes, num_keypoints):
    pose = PoseCodec(STRIDES, ANCHORS, num_classes, num_keypoints)
    no = 5 + num_classes + 3 * num_keypoints
    raw = [torch.randn(2, 3, 256 // s, 192 // s, no) * 3 for s in STRIDES]
    maps = [x.permute(0, 1, 4, 2, 3) for x in raw]  # (B, A, NO, H, W), as YOLOPose.maps
    expected, got = rows_of(pose.decode(raw)), pose.decode_rows(maps)
    assert got.shape == (2, 3 * (32 * 24 + 16 * 12 + 8 * 6 + 4 * 3), no)
    # pixels up to 4 x 925: float32 rounding of a different order of operations
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-3)


def test_decode_rows_hand_worked_values():
    pose = codec()
    raw = zeros(1, 128, 128)
    raw[1][0, 2, 3, 5] = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 2.0, -2.0]
                                      + [0.25, 1.0, 0.0] * 6)
    maps = [x.permute(0, 1, 4, 2, 3) for x in raw]
    row = pose.decode_rows(maps)[0, 3 * 16 * 16 + 2 * 8 * 8 + 3 * 8 + 5]
    # centre ((0.5 * 2 - 0.5 + (5, 3)) * 16 = (88, 56); size (2 * 0.5)^2 * anchor (180, 137)
    assert row[:4].tolist() == pytest.approx([88 - 90, 56 - 68.5, 88 + 90, 56 + 68.5])
    assert row[4:7].tolist() == pytest.approx([0.5, 1 / (1 + math.exp(-2)), 1 / (1 + math.exp(2))])
    # keypoint (0.25 * 2 - 0.5 + 5, 1 * 2 - 0.5 + 3) * 16 = (80, 72), no sigmoid on position
    assert row[7:10].tolist() == pytest.approx([80.0, 72.0, 0.5])


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_decode_rows_traced_at_one_size_runs_at_another():
    pose = codec()
    traced = torch.jit.trace(lambda *maps: pose.decode_rows(list(maps)),
                             tuple(x.permute(0, 1, 4, 2, 3) for x in randn(2, 128, 128)))
    other = [x.permute(0, 1, 4, 2, 3) for x in randn(3, 192, 320)]
    torch.testing.assert_close(traced(*other), pose.decode_rows(other), rtol=0, atol=0)
