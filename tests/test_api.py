"""The Python API's prediction: ``YOLOPC.predict`` on arrays and files, with and without depth."""

import types

import cv2
import numpy as np
import pytest

from yolopc import YOLOPC
from yolopc.data.synth import camera_intrinsics, generate_scene


@pytest.fixture(scope="module")
def model() -> YOLOPC:
    network = YOLOPC.from_preset("yolo-pc-n")
    network.imgsz = 128
    return network


def test_predict_arrays_files_and_stream(model, tmp_path):
    scene = generate_scene(0, seed=2, size=(160, 120))
    results = model.predict(scene.image, conf=0.0001, max_det=4)
    assert len(results) == 1 and (results[0].width, results[0].height) == (160, 120)
    assert 1 <= len(results[0]) <= 4
    backend = model._backend
    cv2.imwrite(str(tmp_path / "a.jpg"), scene.image)
    streamed = model.predict([tmp_path / "a.jpg", scene.image], conf=0.0001, stream=True)
    assert isinstance(streamed, types.GeneratorType)
    names = [r.image for r in streamed]
    assert names == [str(tmp_path / "a.jpg"), "array_0"]
    assert model._backend is backend  # the fused network is made once


def test_predict_with_a_depth_array_gives_3d(model):
    scene = generate_scene(1, seed=2, size=(160, 120))
    camera = camera_intrinsics((160, 120))
    (result,) = model.predict(scene.image, conf=0.0001, max_det=3, depth=scene.depth,
                              camera=camera)
    records = result.to_dict()["shoots"]
    assert records and all(r["pose_3d"] is not None for r in records)
    with pytest.raises(ValueError, match="depth array goes with a single image array"):
        model.predict("x.jpg", depth=np.zeros((120, 160), np.uint16), camera=camera)
    with pytest.raises(ValueError, match="multiple of 64"):
        model.predict(scene.image, imgsz=100)
