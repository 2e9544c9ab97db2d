"""The network: shapes, the paper's Table 3, gradients, fusing."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from yolopc.models.codec import PoseCodec
from yolopc.models.dsconv import DSConv, SnakeConv
from yolopc.models.ela import ELA
from yolopc.models.ghost import GhostConv
from yolopc.models.head import KeypointHead
from yolopc.models.yolo_pose import YOLOPose, preset, preset_names

TABLE_3 = {  # preset: (params in millions, GFLOPs at 640 x 640)
    "yolov7-w6-pose": (79.93, 101.0),
    "ghost": (49.29, 60.1),
    "ghost-ela": (50.34, 60.5),
    "ghost-ela-dsconv": (64.94, 115.2),
    "yolo-pc": (64.94, 115.2),
}


def _out_channels(block: torch.nn.Module) -> int:
    """Output channels of a stage: those of its last ELAN's 1x1 transition."""
    return block[-1].out.conv.out_channels


def _assert_three_levels(model: torch.nn.Module) -> None:
    """A 128 px image gives three levels (strides 8, 16, 32) of 25 values a prediction."""
    with torch.no_grad():
        outputs = model(torch.rand(1, 3, 128, 128))
    assert [tuple(o.shape) for o in outputs] == [(1, 3, 128 // s, 128 // s, 25)
                                                for s in (8, 16, 32)]


def _assert_field_round_trips(config, base, field: str, too_long: tuple[int, ...]) -> None:
    """``config`` (``base`` with ``field`` set) survives a checkpoint's dict; a dict without the
    field (an older checkpoint) rebuilds ``base``; ``too_long`` values for it are refused."""
    from dataclasses import replace

    from yolopc.models.yolo_pose import ModelConfig

    assert ModelConfig.from_dict(config.to_dict()) == config
    old = config.to_dict()
    del old[field]
    assert ModelConfig.from_dict(old) == base
    with pytest.raises(ValueError, match=field):
        YOLOPose(replace(base, **{field: too_long}))


def _params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("name", preset_names())
def test_paper_sizes_give_four_levels_and_the_nano_three_at_two_sizes(name):
    torch.manual_seed(0)
    model = YOLOPose(preset(name)).eval()
    strides = (8, 16, 32) if name.endswith("-n") else (8, 16, 32, 64)
    assert model.strides.tolist() == list(strides)
    assert tuple(model.anchors.shape) == (len(strides), 3, 2)
    for height, width in ((64, 64), (128, 192)):
        with torch.no_grad():
            outputs = model(torch.rand(2, 3, height, width))
        assert [tuple(o.shape) for o in outputs] == [
            (2, 3, height // s, width // s, 25) for s in strides]
        assert all(torch.isfinite(o).all() for o in outputs)


def test_nano_keeps_every_paper_module_in_its_own_topology():
    model = YOLOPose(preset("yolo-pc-n"))
    kinds = {type(m) for m in model.modules()}
    assert {GhostConv, ELA, DSConv} <= kinds and model.config.box_loss == "eiou"
    snakes = [name for name, m in model.named_modules() if isinstance(m, DSConv)]
    assert snakes and all(name.startswith("backbone.stages.2.") for name in snakes)
    head = next(m for m in model.modules() if isinstance(m, KeypointHead))
    depthwise = [m for m in head.kpt[0] if type(m).__name__ == "DWConv"]
    assert len(depthwise) == 4


@pytest.mark.parametrize("name", list(TABLE_3))
def test_parameter_counts_reproduce_table_3(name):
    expected_params, _ = TABLE_3[name]
    params = _params(YOLOPose(preset(name))) / 1e6
    assert params == pytest.approx(expected_params, rel=0.03)


@pytest.mark.parametrize("name", list(TABLE_3))
def test_gflops_reproduce_table_3(name):
    # Every layer's cost scales with the pixel count, so 320 x 320 counts a quarter of 640.
    _, expected_gflops = TABLE_3[name]
    model = YOLOPose(preset(name)).eval()
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(torch.zeros(1, 3, 320, 320))
    assert 4 * counter.get_total_flops() / 1e9 == pytest.approx(expected_gflops, rel=0.10)


def test_switches_put_the_paper_modules_in_place():
    plain = YOLOPose(preset("yolov7-w6-pose-n"))
    pc = YOLOPose(preset("yolo-pc-n"))
    assert not any(isinstance(m, (GhostConv, ELA, DSConv)) for m in plain.modules())
    assert any(isinstance(m, GhostConv) for m in pc.modules())
    assert sum(isinstance(m, ELA) for m in pc.neck.spp.modules()) == 2
    assert not any(isinstance(m, DSConv) for m in pc.neck.modules())
    assert any(isinstance(m, DSConv) for m in pc.backbone.modules())
    assert preset("yolo-pc").box_loss == "eiou" and preset("ghost-ela-dsconv").box_loss == "ciou"


def test_nano_costs_no_more_than_yolov8n_pose():
    """yolov8n-pose: 9.4 GFLOPs at 640; the nano must not cost more, nor be a toy."""
    model = YOLOPose(preset("yolo-pc-n")).eval()
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(torch.zeros(1, 3, 320, 320))
    assert 4.0 < 4 * counter.get_total_flops() / 1e9 < 9.4
    sizes = [_params(YOLOPose(preset(f"yolo-pc{s}"))) for s in ("-n", "-s", "-m")]
    assert sizes == sorted(sizes) and sizes[-1] < TABLE_3["yolo-pc"][0] * 1e6


def test_stem_and_channel_multiple_are_settings_that_old_configs_keep():
    """``stem="conv"`` is one strided conv on the RGB input; ``channel_multiple`` rounds every
    width; ``ghost_kernel`` is every GhostConv's cheap depthwise kernel; a saved config without
    these keys (older checkpoints) rebuilds the ReOrg stem, multiples of 8 and 5 x 5."""
    from dataclasses import replace

    from yolopc.models.common import ReOrg
    from yolopc.models.yolo_pose import ModelConfig

    base = replace(preset("yolo-pc-n"), stem="reorg", channel_multiple=8, ghost_kernel=5,
                   dsconv_chain=((2, 4),), stem_channels=())
    old = base.to_dict()
    del old["stem"], old["channel_multiple"], old["ghost_kernel"]
    rebuilt = ModelConfig.from_dict(old)
    assert rebuilt == base
    assert isinstance(YOLOPose(rebuilt).backbone.stem[0], ReOrg)

    conv_stem = YOLOPose(replace(base, stem="conv")).eval()
    first = conv_stem.backbone.stem[0].conv
    assert (first.in_channels, first.stride) == (3, (2, 2))
    _assert_three_levels(conv_stem)
    wide = YOLOPose(replace(base, channel_multiple=16))
    narrow = YOLOPose(base)
    stage_widths = [[_out_channels(stage) for stage in m.backbone.stages] for m in (narrow, wide)]
    assert stage_widths[0] == [40, 80, 160, 240]  # 128, 256, 512, 768 x 0.3125, multiples of 8
    assert stage_widths[1] == [48, 80, 160, 240]  # the same rounded up to multiples of 16
    assert [conv.in_channels // 2 for conv in wide.head.det] == [48, 80, 128]
    with pytest.raises(ValueError, match="stem"):
        YOLOPose(replace(base, stem="focus"))
    cheap = {m.cheap.conv.kernel_size for m in YOLOPose(replace(base, ghost_kernel=3)).modules()
             if isinstance(m, GhostConv)}
    assert cheap == {(3, 3)}
    assert {m.cheap.conv.kernel_size for m in narrow.modules() if isinstance(m, GhostConv)} == {
        (5, 5)}


def test_stem_channels_set_the_two_high_resolution_widths_and_old_configs_keep_them():
    """``stem_channels`` (stem, stride-4 stage) are taken as they are, not scaled; the later
    stages, the neck and the head keep their scaled widths; an older config without the key
    rebuilds the scaled widths; a wrong length is refused with the setting's name."""
    from dataclasses import replace

    base = replace(preset("yolo-pc-n"), stem_channels=())
    slim = replace(base, stem_channels=(16, 32))
    wide, narrow = YOLOPose(base), YOLOPose(slim).eval()
    assert narrow.backbone.stem[0].conv.out_channels == 16
    assert [_out_channels(stage) for stage in narrow.backbone.stages] == [32, 80, 160, 240]
    assert [_out_channels(stage) for stage in wide.backbone.stages] == [40, 80, 160, 240]
    assert wide.backbone.stem[0].conv.out_channels == 24
    assert [c.in_channels for c in narrow.head.det] == [c.in_channels for c in wide.head.det]
    _assert_three_levels(narrow)
    _assert_field_round_trips(slim, base, "stem_channels", (16, 32, 64))


def test_backbone_chain_depths_set_each_stage_and_zero_drops_its_elan():
    """``backbone_chain_depths`` sets the ELAN chain of the first stages as given (0: the stage
    is its stride-2 conv alone), keeps the snake where the chain still has its conv, leaves the
    other stages and the neck alone, and round-trips through a checkpoint's config."""
    from dataclasses import replace

    from yolopc.models.elan import ELAN

    base = replace(preset("yolo-pc-n"), backbone_chain_depths=())
    lean = replace(base, backbone_chain_depths=(0, 2, 1))
    default, model = YOLOPose(base), YOLOPose(lean).eval()
    assert [len(stage) for stage in model.backbone.stages] == [1, 2, 2, 2]
    chains = [len(stage[1].chain) for stage in model.backbone.stages[1:]]
    assert chains == [2, 1, 2]
    assert [len(stage[1].chain) for stage in default.backbone.stages] == [2, 2, 2, 2]
    assert isinstance(model.backbone.stages[2][1].chain[0], DSConv)  # the stride-16 snake
    assert not any(isinstance(m, DSConv) for m in model.backbone.stages[2][1].chain[1:])
    neck = [len(m.chain) for m in model.neck.modules() if isinstance(m, ELAN)]
    assert neck == [len(m.chain) for m in default.neck.modules() if isinstance(m, ELAN)]
    assert _params(model) < _params(default)
    _assert_three_levels(model)
    _assert_field_round_trips(lean, base, "backbone_chain_depths", (1, 1, 1, 1, 1))


def test_dense_keypoint_tower_is_full_convs_and_old_configs_keep_the_depthwise_one():
    """``kpt_tower="dense"``: each level's keypoint branch is ``tower_depth`` full 3x3 convs at
    ``max(channels // 4, outputs)`` channels and a 1x1 conv, the detection branch unchanged; a
    config without the key (an older checkpoint) rebuilds the depthwise tower; an unknown kind
    is refused with the choices."""
    from dataclasses import replace

    from yolopc.models.common import Conv
    from yolopc.models.yolo_pose import ModelConfig

    base = replace(preset("yolo-pc-n"), kpt_detail=0)  # the level's own channels alone
    dense_config = replace(base, kpt_tower="dense")
    dense, depthwise = YOLOPose(dense_config).eval(), YOLOPose(base)
    outputs = 3 * (3 * 6)  # anchors x (x, y, conf) x keypoints
    for tower, channels in zip(dense.head.kpt, (80, 160, 240)):
        convs = [m for m in tower if isinstance(m, Conv)]
        width = max(channels // 4, outputs)
        assert [(c.conv.in_channels, c.conv.out_channels, c.conv.kernel_size, c.conv.groups)
                for c in convs] == [(channels, width, (3, 3), 1)] + [(width, width, (3, 3), 1)] * (
                    base.tower_depth - 1)
        assert (tower[-1].in_channels, tower[-1].out_channels) == (width, outputs)
    assert all(m.conv.groups > 1 for t in depthwise.head.kpt for m in t[::2][:2])
    assert [c.out_channels for c in dense.head.det] == [c.out_channels for c in depthwise.head.det]
    _assert_three_levels(dense)
    assert ModelConfig.from_dict(dense_config.to_dict()) == dense_config
    old = dense_config.to_dict()
    del old["kpt_tower"]
    assert ModelConfig.from_dict(old) == base
    with pytest.raises(ValueError, match="depthwise"):
        YOLOPose(replace(base, kpt_tower="wide"))


def test_keypoint_detail_feeds_only_the_finest_keypoint_tower_and_old_configs_keep_none():
    """``kpt_detail=C`` (the nano's default, 32): the stride-4 stage, folded to stride 8,
    reaches the stride-8 keypoint outputs (and only keypoint outputs: the boxes and the coarser
    levels do not move when it changes); a config without the key (a checkpoint older than the
    option) has no detail branch; the model fuses and exports its numbers unchanged."""
    from dataclasses import replace

    from yolopc.models.yolo_pose import ModelConfig

    torch.manual_seed(0)
    config = preset("yolo-pc-n")
    assert config.kpt_detail == 32 and preset("yolo-pc-s").kpt_detail == 0
    base = replace(config, kpt_detail=0)
    model = YOLOPose(config).eval()
    assert model.head.kpt[0][0].conv.in_channels == 80 + 32  # depthwise over both
    assert [t[0].conv.in_channels for t in model.head.kpt[1:]] == [160, 240]
    x = torch.rand(1, 3, 128, 128)
    with torch.no_grad():
        before = model(x)
        model.detail[1].conv.weight.mul_(-2.0)  # other detail features, the same network else
        after = model(x)
    kpt = slice(5 + config.num_classes, None)
    assert not torch.allclose(before[0][..., kpt], after[0][..., kpt])
    assert torch.equal(before[0][..., :kpt.start], after[0][..., :kpt.start])
    assert all(torch.equal(b, a) for b, a in zip(before[1:], after[1:]))
    with torch.no_grad():
        fused = YOLOPose(config).eval()
        fused.load_state_dict(model.state_dict())
        fused.fuse()
        for a, b in zip(model(x), fused(x)):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
    old = config.to_dict()
    del old["kpt_detail"]
    assert ModelConfig.from_dict(old) == base and YOLOPose(base).detail is None
    with pytest.raises(ValueError, match="kpt_detail"):
        YOLOPose(replace(base, kpt_detail=-1))


def test_unknown_preset_lists_the_choices():
    with pytest.raises(ValueError, match="yolo-pc-n"):
        preset("yolo-pc-xl")


def test_gradient_reaches_every_parameter():
    """Every parameter learns; the snake offset convs and the refiner's first layers once the
    zero-started layers after them move (the nano with the refiner option, kpt_refine)."""
    from dataclasses import replace

    torch.manual_seed(0)
    model = YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=16)).train()
    snakes = [m for m in model.modules() if isinstance(m, SnakeConv)]
    outputs = model(torch.rand(2, 3, 128, 128))
    loss = sum((o * torch.randn_like(o)).sum() for o in outputs)
    loss.backward()

    def without_gradient(skip: tuple[str, ...]) -> list[str]:
        return [n for n, p in model.named_parameters()
                if (p.grad is None or not torch.any(p.grad != 0)) and not n.startswith(skip)
                and not n.endswith(skip)]

    before_refiner = ("refiner.fine.", "refiner.mlp.weight1", "refiner.mlp.bias1")
    assert without_gradient(("offset.conv.weight", *before_refiner)) == []
    assert snakes and all(s.offset.bn.weight.grad.abs().sum() > 0 for s in snakes)
    model.zero_grad()
    for snake in snakes:
        torch.nn.init.ones_(snake.offset.bn.weight)
    with torch.no_grad():
        model.refiner.mlp.weight2.normal_()
    sum((o * torch.randn_like(o)).sum() for o in model(torch.rand(2, 3, 128, 128))).backward()
    assert without_gradient(()) == []


def test_fused_model_matches_unfused():
    torch.manual_seed(0)
    model = YOLOPose(preset("yolo-pc-n"))
    model.train()
    with torch.no_grad():  # give BatchNorm real statistics
        for _ in range(3):
            model(torch.rand(2, 3, 128, 128))
    model.eval()
    x = torch.rand(1, 3, 128, 192)
    with torch.no_grad():
        before = model(x)
        model.fuse()
        after = model(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    for a, b in zip(before, after):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def test_channels_first_output_holds_the_same_numbers():
    torch.manual_seed(0)
    model = YOLOPose(preset("yolo-pc-n")).eval()
    x = torch.rand(2, 3, 128, 192)
    with torch.no_grad():
        outputs, maps = model(x), model(x, channels_first=True)
    no = 5 + model.config.num_classes + 3 * model.config.num_keypoints
    for out, m, stride in zip(outputs, maps, model.strides.tolist()):
        assert m.shape == (2, 3, no, 128 // stride, 192 // stride)
        assert torch.equal(m.permute(0, 1, 3, 4, 2), out)


def test_anchors_given_to_the_model_drive_decoding():
    model = YOLOPose(preset("yolo-pc-n")).eval()
    anchors = torch.arange(1, 19, dtype=torch.float32).view(3, 3, 2) * 5
    model.set_anchors(anchors)
    assert torch.equal(model.anchors, anchors)
    assert model.config.anchors[0] == (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    with torch.no_grad():
        raw = model(torch.rand(1, 3, 64, 64))
    boxes = PoseCodec(model.strides.tolist(), model.anchors).decode(raw)["boxes"]
    assert boxes.shape == (1, 3 * (64 + 16 + 4), 4)
