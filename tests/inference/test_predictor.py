"""The predictor: letterbox and scale back exactly, every kind of source, batching, 3D, errors."""

import json

import cv2
import jsonschema
import numpy as np
import pytest

from square_backend import WhiteSquareBackend, square_image
from yolopc import schema
from yolopc.data.depth_maps import find_depth, read_camera
from yolopc.data.synth import synthesize
from yolopc.inference.predictor import Predictor, letterbox_image
from yolopc.inference.results import load_json_schema
from yolopc.inference.sources import iter_frames
from yolopc.inference.writer import PredictionWriter

VALIDATOR = jsonschema.Draft202012Validator(load_json_schema())


@pytest.mark.parametrize("size,box", [((400, 200), (100, 40, 180, 160)),
                                      ((150, 300), (20, 200, 90, 290)),
                                      ((128, 128), (0, 0, 64, 32))])
def test_boxes_and_keypoints_come_back_in_original_pixels(size, box):
    predictor = Predictor(WhiteSquareBackend(128), conf=0.25)
    result = predictor.predict_arrays([square_image(*size, box)])[0]
    assert (result.width, result.height) == size and len(result) == 1
    scale = max(size) / 128  # one letterboxed pixel in original pixels
    np.testing.assert_allclose(result.boxes[0], box, atol=scale + 1e-6)
    x1, y1, x2, y2 = box
    np.testing.assert_allclose(result.keypoints[0, schema.KEYPOINT_INDEX["picking_point"], :2],
                               [(x1 + x2) / 2, y2], atol=scale + 1e-6)


def test_letterbox_matches_the_training_loader():
    image = square_image(200, 100, (10, 10, 50, 50))
    tensor, ratio, pad = letterbox_image(image, 128)
    assert tensor.shape == (3, 128, 128) and tensor.dtype == np.float32
    assert ratio == (0.64, 0.64) and pad == (0.0, 32.0)
    assert tensor.max() == 1.0 and abs(tensor[:, 0, 0] - 114 / 255).max() < 1e-6  # grey pad


def test_sources_folders_globs_arrays_and_batches(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), square_image(96, 64, (10, 10, 30, 40)))
    cv2.imwrite(str(tmp_path / "img0_depth.png"), np.zeros((64, 96), np.uint16))
    (tmp_path / "notes.txt").write_text("not an image")
    backend = WhiteSquareBackend(128)
    predictor = Predictor(backend, batch=2)
    results = predictor([tmp_path, str(tmp_path / "img1.*"), square_image(50, 50, (5, 5, 9, 9))])
    assert [r.image.rsplit("/", 1)[-1] for r in results] == [
        "img0.png", "img1.png", "img2.png", "img1.png", "array_0"]
    assert backend.batches == [2, 2, 1]
    assert all(len(r) == 1 for r in results)


def test_video_frames_have_their_index_and_go_to_one_jsonl(tmp_path):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5, (96, 64))
    for i in range(4):
        writer.write(square_image(96, 64, (10 + 5 * i, 10, 40 + 5 * i, 50)))
    writer.release()
    predictor = Predictor(WhiteSquareBackend(128), batch=3)
    out = tmp_path / "out"
    with PredictionWriter(out, save_json=True, save_img=True) as sink:
        for result in predictor.stream([video]):
            sink.write(result)
    lines = (out / "clip.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [r["frame"] for r in records] == [0, 1, 2, 3]
    for record in records:
        VALIDATOR.validate(record)
    lefts = [r["shoots"][0]["box"][0] for r in records]
    assert lefts == sorted(lefts) and lefts[-1] - lefts[0] == pytest.approx(15, abs=2)
    assert sorted(p.name for p in (out / "clip").iterdir()) == [f"{i:06d}.jpg" for i in range(4)]


def test_unreadable_and_missing_sources_are_named(tmp_path):
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    predictor = Predictor(WhiteSquareBackend(128))
    errors = []
    assert list(predictor.stream([tmp_path], on_error=lambda f: errors.append(f.error))) == []
    assert len(errors) == 1 and "broken.jpg" in errors[0]
    with pytest.raises(ValueError, match="broken.jpg"):
        predictor(tmp_path / "broken.jpg")
    with pytest.raises(FileNotFoundError, match="nowhere.jpg"):
        predictor(tmp_path / "nowhere.jpg")
    with pytest.raises(ValueError, match="uint8"):
        predictor(np.zeros((10, 10, 3), np.float32))


def test_depth_maps_and_camera_give_3d_in_the_json(tmp_path):
    synthesize(tmp_path, 1, seed=3, size=(160, 120))
    image = tmp_path / "tea_00000.jpg"
    assert find_depth(tmp_path, image) == tmp_path / "tea_00000_depth.png"
    cv2.imwrite(str(image), square_image(160, 120, (60, 30, 100, 90)))
    depth = np.full((120, 160), 400, np.uint16)
    cv2.imwrite(str(tmp_path / "tea_00000_depth.png"), depth)
    camera = read_camera(tmp_path / "camera.json")
    result = Predictor(WhiteSquareBackend(128))(image, depth=tmp_path, camera=camera)[0]
    record = result.to_dict()
    VALIDATOR.validate(record)
    (shoot,) = record["shoots"]
    u, v = shoot["picking_point"]
    expected = [(u - camera["cx"]) * 400 / camera["fx"], (v - camera["cy"]) * 400 / camera["fy"],
                400]
    np.testing.assert_allclose(shoot["picking_point_3d_mm"], expected, atol=0.01)
    assert shoot["pose_3d"]["overall_angle_3d_deg"] == pytest.approx(0, abs=1)
    with pytest.raises(ValueError, match="fx"):
        (tmp_path / "bad.json").write_text(json.dumps({"fy": 1, "cx": 1, "cy": 1}))
        read_camera(tmp_path / "bad.json")
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "tea_00000_depth.png"), np.ones((10, 10), np.uint16))
    with pytest.raises(ValueError, match="10x10 but its image is 160x120"):
        Predictor(WhiteSquareBackend(128))(image, depth=small, camera=camera)


@pytest.fixture(scope="module")
def nano():
    import torch

    from yolopc.models.yolo_pose import YOLOPose, preset

    torch.manual_seed(0)
    return YOLOPose(preset("yolo-pc-n")).eval()


def test_bf16_backend_keeps_float32_decoding_and_agrees_with_fp32(nano):
    import torch

    from yolopc.inference.predictor import TorchBackend

    fp32 = TorchBackend(nano, 128, dtype="fp32")
    bf16 = TorchBackend(nano, 128, dtype="bf16")
    weights = [p.dtype for p in bf16.network.parameters()]
    assert set(weights) == {torch.bfloat16}
    assert bf16.network.model.anchors.dtype == torch.float32
    torch.testing.assert_close(bf16.network.model.anchors, fp32.network.model.anchors)
    images = np.random.default_rng(0).random((2, 3, 128, 128), np.float32)
    a, b = fp32(images), bf16(images)
    assert a.shape == b.shape and b.dtype == np.float32
    # bf16 keeps 8 bits of mantissa (measured here: objectness within 1e-4, confident boxes
    # within 0.003 px at the median): far inside these bounds, far from a wrong decode
    assert np.abs(a[..., 4] - b[..., 4]).max() < 0.01
    confident = a[..., 4] > np.quantile(a[..., 4], 0.9)
    assert np.median(np.abs(a[..., :4] - b[..., :4])[confident]) < 0.5


def test_auto_dtype_keeps_fp32_unless_the_half_type_is_timed_faster(nano, monkeypatch):
    from yolopc.inference.predictor import TorchBackend

    monkeypatch.setattr(TorchBackend, "native_half", lambda self: None)
    assert TorchBackend(nano, 64, dtype="auto").dtype == "fp32"
    monkeypatch.setattr(TorchBackend, "native_half", lambda self: "bf16")
    backend = TorchBackend(nano, 64, dtype="auto")
    timings = backend.dtype_timings
    assert set(timings) == {"fp32", "bf16"}
    faster = timings["bf16"] < 0.9 * timings["fp32"]
    assert backend.dtype == ("bf16" if faster else "fp32")


def test_unsupported_dtypes_are_refused_with_a_reason(nano, tmp_path):
    from yolopc.inference.predictor import TorchBackend, load_backend

    assert TorchBackend(nano, 64, dtype="half").dtype == "bf16"  # --half on a CPU
    with pytest.raises(ValueError, match="GPU"):
        TorchBackend(nano, 64, dtype="fp16")
    with pytest.raises(ValueError, match="unknown dtype"):
        TorchBackend(nano, 64, dtype="int4")
    onnx_file = tmp_path / "m.onnx"
    onnx_file.write_bytes(b"")
    with pytest.raises(ValueError, match="precision it was exported in"):
        load_backend(onnx_file, dtype="bf16")


def test_large_jpegs_decode_at_a_reduced_scale_and_results_stay_in_file_pixels(tmp_path):
    # without kept images, a JPEG 8x the input size is decoded at 1/8 (libjpeg's DCT
    # scaling); boxes, keypoints, image size and the depth map still refer to the file
    box = (256, 192, 512, 448)  # on 8 x 8 blocks
    path = tmp_path / "big.jpg"
    cv2.imwrite(str(path), square_image(1024, 768, box), [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(tmp_path / "big_depth.png"), np.full((768, 1024), 500, np.uint16))
    frame = next(iter_frames([path], min_side=128))
    assert frame.image.shape == (96, 128, 3) and frame.size == (1024, 768)
    assert next(iter_frames([path], min_side=200)).image.shape == (192, 256, 3)  # 1/4
    assert next(iter_frames([path])).image.shape == (768, 1024, 3)
    camera = {"fx": 600.0, "fy": 600.0, "cx": 512.0, "cy": 384.0}
    full, reduced = (Predictor(WhiteSquareBackend(128), keep_images=keep)(
        path, depth=tmp_path, camera=camera)[0] for keep in (True, False))
    assert full.original.shape == (768, 1024, 3) and reduced.original is None
    for result in (full, reduced):
        assert (result.width, result.height) == (1024, 768) and len(result) == 1
        np.testing.assert_allclose(result.boxes[0], box, atol=8 + 1e-6)  # a letterbox pixel
        x1, y1, x2, y2 = box
        np.testing.assert_allclose(
            result.keypoints[0, schema.KEYPOINT_INDEX["picking_point"], :2],
            [(x1 + x2) / 2, y2], atol=8 + 1e-6)
        assert result.to_dict()["shoots"][0]["picking_point_3d_mm"][2] == pytest.approx(500)


def test_dtype_auto_is_not_swayed_by_a_busy_spell(monkeypatch):
    """bf16 is only 5% faster here, so fp32 must stay, even when the machine is five times
    slower during the first runs (the old sequential timing then took fp32 for the slow one)."""
    import time

    from yolopc.inference.predictor import TorchBackend
    from yolopc.models.yolo_pose import YOLOPose, preset

    clock, calls = [0.0], []

    def fake_forward(self, images):
        load = 5.0 if 1 <= len(calls) <= 3 else 1.0
        calls.append(self.dtype)
        clock[0] += {"fp32": 10.0, "bf16": 9.5}[self.dtype] * load / 1000
        return np.zeros((len(images), 0, 25), np.float32)

    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(TorchBackend, "native_half", lambda self: "bf16")
    monkeypatch.setattr(TorchBackend, "__call__", fake_forward)
    backend = TorchBackend(YOLOPose(preset("yolo-pc-n")), 64, dtype="auto")
    assert backend.dtype == "fp32"
    assert backend.dtype_timings == pytest.approx({"fp32": 10.0, "bf16": 9.5})
    assert calls.count("fp32") == calls.count("bf16") >= 5
