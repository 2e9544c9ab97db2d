"""Checkpoints load with weights_only=True and restore the exact model."""

from __future__ import annotations

import pytest
import torch

from yolopc import YOLOPC
from yolopc.models.checkpoint import CheckpointError, load_checkpoint


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    torch.manual_seed(0)
    model = YOLOPC.from_preset("yolo-pc-n")
    model.model.set_anchors(torch.arange(1, 19, dtype=torch.float32).view(3, 3, 2) * 4)
    path = tmp_path_factory.mktemp("ckpt") / "best.pt"
    model.save(path, train_args={"epochs": 3}, metrics={"pose_AP50": 0.5}, epoch=2)
    return model, path


def test_checkpoint_is_a_plain_dict_readable_with_weights_only(saved):
    _, path = saved
    checkpoint = torch.load(path, weights_only=True)
    assert checkpoint["format"] == "yolopc-checkpoint"
    assert checkpoint["class_names"] == ["Bud1", "Bud2"]
    assert checkpoint["keypoint_names"][5] == "picking_point"
    assert checkpoint["model_config"]["name"] == "yolo-pc-n"
    assert checkpoint["train_args"] == {"epochs": 3} and checkpoint["epoch"] == 2
    assert checkpoint["anchors"].shape == (3, 3, 2)


def test_load_restores_the_exact_model(saved):
    original, path = saved
    restored = YOLOPC.load(path)
    assert restored.model.config == original.model.config
    assert torch.equal(restored.model.anchors, original.model.anchors)
    x = torch.rand(1, 3, 128, 128)
    original.model.eval()
    restored.model.eval()
    with torch.no_grad():
        for a, b in zip(original.model(x), restored.model(x)):
            assert torch.equal(a, b)
    assert restored.checkpoint["metrics"] == {"pose_AP50": 0.5}


def test_saving_leaves_no_temporary_files(saved):
    _, path = saved
    assert sorted(p.name for p in path.parent.iterdir()) == ["best.pt"]


def test_truncated_checkpoint_gives_a_clear_error(saved, tmp_path):
    _, path = saved
    broken = tmp_path / "broken.pt"
    broken.write_bytes(path.read_bytes()[: 5000])
    with pytest.raises(CheckpointError, match="broken.pt: not a readable checkpoint"):
        YOLOPC.load(broken)


def test_foreign_checkpoint_gives_a_clear_error(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"model": {"weight": torch.zeros(3)}}, path)
    with pytest.raises(CheckpointError, match="not a yolopc checkpoint"):
        YOLOPC.load(path)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_wrong_shape_names_the_tensor(saved, tmp_path):
    _, path = saved
    checkpoint = torch.load(path, weights_only=True)
    key = "head.det.0.weight"
    checkpoint["model_state"][key] = torch.zeros(1, 1, 1, 1)
    bad = tmp_path / "bad.pt"
    torch.save(checkpoint, bad)
    with pytest.raises(CheckpointError, match=r"head\.det\.0\.weight"):
        YOLOPC.load(bad)
