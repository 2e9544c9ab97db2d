"""Weights shipped in the package and loaded by name (``yolopc.weights``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import yolopc.weights as weights
from yolopc import YOLOPC
from yolopc.models.checkpoint import CheckpointError, checkpoint_dict, load_checkpoint
from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.weights import half_state, resolve_weights, state_sha256


@pytest.fixture()
def shipped_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An install whose weights folder is ``tmp_path`` (empty until a test writes to it)."""
    monkeypatch.setattr(weights, "FOLDER", tmp_path)
    return tmp_path


def test_a_path_is_a_path_and_a_missing_named_file_says_so(shipped_folder: Path) -> None:
    assert resolve_weights("runs/train/weights/best.pt") == Path("runs/train/weights/best.pt")
    with pytest.raises(CheckpointError, match="yolo-pc-n-synth: the named weights are not in"):
        load_checkpoint("yolo-pc-n-synth")


def test_named_float16_weights_load_by_name_into_a_float32_network(shipped_folder: Path) -> None:
    torch.manual_seed(0)
    model = YOLOPose(preset("yolo-pc-n")).eval()
    checkpoint = checkpoint_dict(model, imgsz=320)
    checkpoint["model_state"] = half_state(checkpoint["model_state"])
    torch.save(checkpoint, shipped_folder / weights.NAMED_WEIGHTS["yolo-pc-n-synth"])
    loaded = YOLOPC.load("yolo-pc-n-synth").model.eval()
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    images = torch.rand(1, 3, 128, 128)
    with torch.no_grad():
        for a, b in zip(model(images), loaded(images)):
            assert torch.allclose(a, b, atol=2e-2, rtol=2e-2)  # float16 rounding only
    # a file of that name in the working folder is a path, not the shipped weights
    assert not weights.is_named(shipped_folder / "yolo-pc-n-synth.pt")


def test_weights_hash_sees_any_change() -> None:
    state = half_state(YOLOPose(preset("yolo-pc-n")).state_dict())
    before = state_sha256(state)
    assert state_sha256(dict(reversed(list(state.items())))) == before  # order-free
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = state[name].clone()
    state[name].view(-1)[0] += 1
    assert state_sha256(state) != before
    assert all(v.dtype in (torch.float16, torch.int64) for v in state.values())


def test_weights_none_trains_from_scratch_and_a_name_starts_from_the_shipped_file(
        shipped_folder: Path) -> None:
    from yolopc.config import TrainConfig
    from yolopc.engine.fit import build_model

    assert build_model(TrainConfig(weights="none")).config == preset("yolo-pc-n")
    torch.manual_seed(1)
    start = YOLOPose(preset("yolo-pc-n"))
    torch.save(checkpoint_dict(start), shipped_folder / "yolo-pc-n-synth.pt")
    built = build_model(TrainConfig(weights="yolo-pc-n-synth"))
    assert all(torch.equal(a, b) for a, b in zip(start.state_dict().values(),
                                                 built.state_dict().values()))


def test_the_shipped_weights_load_offline_match_their_hash_and_find_shoots() -> None:
    """The file inside the package: a safe torch.load, a few MB, its weights the ones its
    metadata hashes, the nano's own network, and it finds the shoots of a synthetic scene."""
    from yolopc.data.synth import generate_scene

    path = resolve_weights("yolo-pc-n-synth")
    assert path.parent == weights.FOLDER and path.stat().st_size < 20 * 2**20
    checkpoint = torch.load(path, weights_only=True, map_location="cpu")
    info = checkpoint["pretrained"]
    assert info["name"] == "yolo-pc-n-synth" and info["corpus"]["generator"].endswith("--broad")
    assert state_sha256(checkpoint["model_state"]) == info["weights_sha256"]
    model = YOLOPC.load("yolo-pc-n-synth")
    nano = preset("yolo-pc-n")  # today's nano, its anchors re-fitted to the corpus
    assert replace(model.model.config, anchors=nano.anchors) == nano
    scene = generate_scene(3, seed=5)  # a seed the corpus (1000) never drew
    (result,) = model.predict(scene.image, imgsz=320)
    boxes = np.array([s.box for s in scene.shoots])
    found = sum(float(np.max(_iou(box, boxes))) >= 0.5 for box in result.boxes)
    assert found >= len(scene.shoots) // 2, (found, len(scene.shoots))


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lt, rb = np.maximum(box[:2], boxes[:, :2]), np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    return inter / (np.prod(box[2:] - box[:2]) + areas - inter)
