"""The HTTP service: endpoints, every kind of bad input (a 4xx with a JSON message, never a 5xx),
3D with depth and camera, and a real uvicorn server under a burst of concurrent requests."""

import http.client
import json
import socket
import threading
import time
import uuid
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
uvicorn = pytest.importorskip("uvicorn")
from fastapi.testclient import TestClient  # noqa: E402
from jsonschema import Draft202012Validator  # noqa: E402

from square_backend import WhiteSquareBackend, square_image  # noqa: E402
from yolopc import __version__, schema  # noqa: E402
from yolopc.data.synth import camera_intrinsics, generate_scene  # noqa: E402
from yolopc.inference.predictor import TorchBackend  # noqa: E402
from yolopc.inference.results import load_json_schema  # noqa: E402
from yolopc.serve import app as app_module  # noqa: E402
from yolopc.serve.app import create_app  # noqa: E402

SIZE = (160, 120)
MAX_BYTES = 200_000
MAX_PIXELS = 100_000
LOW_CONF = "conf=0.001"  # a random network's scores are tiny: this keeps some shoots
VALIDATOR = Draft202012Validator(load_json_schema())


def encode(array: np.ndarray, suffix: str = ".jpg") -> bytes:
    ok, data = cv2.imencode(suffix, array)
    assert ok
    return data.tobytes()


def multipart(files: dict[str, tuple[str, bytes]],
              fields: dict[str, str] | None = None) -> tuple[bytes, str]:
    """A multipart/form-data body and its Content-Type, built by hand."""
    boundary = uuid.uuid4().hex
    parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n'
             f'{value}\r\n'.encode() for name, value in (fields or {}).items()]
    for name, (filename, data) in files.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; '
                     f'filename="{filename}"\r\nContent-Type: application/octet-stream\r\n\r\n'
                     .encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


@pytest.fixture(scope="module")
def backend() -> TorchBackend:
    import torch

    from yolopc.api import YOLOPC

    torch.manual_seed(0)
    model = YOLOPC.from_preset("yolo-pc-n")
    model.imgsz = 128
    return TorchBackend(model.model, 128)


@pytest.fixture(scope="module")
def app(backend):
    return create_app(backend, max_bytes=MAX_BYTES, max_pixels=MAX_PIXELS, model_name="test")


@pytest.fixture(scope="module")
def client(app) -> TestClient:
    return TestClient(app)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(0, size=SIZE)


@pytest.fixture(scope="module")
def inputs(scene) -> dict[str, Any]:
    """Encoded test files: a good JPEG, its depth map, the camera, and junk."""
    jpeg = encode(scene.image)
    noise = np.random.default_rng(0).integers(0, 256, (300, 400, 3), np.uint8)
    return {
        "jpeg": jpeg,
        "depth": encode(scene.depth, ".png"),
        "camera": {key: camera_intrinsics(SIZE)[key] for key in ("fx", "fy", "cx", "cy")},
        "truncated_jpeg": jpeg[: len(jpeg) // 2],
        "truncated_png": encode(scene.image, ".png")[:-100],
        "oversized": encode(noise, ".png"),  # a valid image over MAX_BYTES
        "small_depth": encode(cv2.resize(scene.depth, (80, 60)), ".png"),
        "colour_depth": encode(scene.image, ".png"),
    }


def post(client: TestClient, files: dict, fields: dict | None = None, query: str = "",
         **kwargs: Any):
    body, content_type = multipart(files, fields)
    return client.post(f"/v1/predict?{query}", content=body,
                       headers={"content-type": content_type}, **kwargs)


def camera_fields(camera: dict[str, float]) -> dict[str, str]:
    return {key: str(value) for key, value in camera.items()}


def test_health_and_model(client):
    assert client.get("/health").json() == {"status": "ok"}
    info = client.get("/v1/model").json()
    assert info["name"] == "test" and info["version"] == __version__
    assert info["imgsz"] == 128 and info["backend"] == "torch"
    assert info["classes"] == list(schema.CLASS_NAMES)
    assert info["keypoints"] == list(schema.KEYPOINT_NAMES)
    assert info["class_keypoints"] == {"Bud1": list(schema.CLASS_KEYPOINTS["Bud1"]),
                                       "Bud2": list(schema.KEYPOINT_NAMES)}


def test_predict_answers_a_schema_valid_record(client, inputs):
    response = post(client, {"image": ("scene.jpg", inputs["jpeg"])}, query=LOW_CONF)
    assert response.status_code == 200, response.text
    record = response.json()
    VALIDATOR.validate(record)
    assert (record["image"], record["width"], record["height"]) == ("scene.jpg", *SIZE)
    assert record["shoots"], "conf 0.001 should keep some shoots of a random network"
    assert all(shoot["confidence"] >= 0.001 for shoot in record["shoots"])
    assert all(shoot["picking_point_3d_mm"] is None for shoot in record["shoots"])


def test_predict_without_shoots_and_without_filename(client, inputs):
    response = post(client, {"image": ("", inputs["jpeg"])}, query="conf=1")
    assert response.status_code == 200, response.text
    record = response.json()
    VALIDATOR.validate(record)
    assert record["image"] == "upload" and record["shoots"] == []


def test_query_thresholds_change_the_result(client, inputs):
    files = {"image": ("a.jpg", inputs["jpeg"])}
    many = post(client, files, query="conf=0.001").json()["shoots"]
    few = post(client, files, query="conf=0.01").json()["shoots"]
    assert len(few) < len(many)
    strict = post(client, files, query="conf=0.001&kpt_conf=1").json()["shoots"]
    assert all(set(s["pose"]["missing_keypoints"]) == set(s["keypoints"]) for s in strict)


@pytest.mark.parametrize("camera_as_json", [False, True])
def test_depth_and_camera_give_3d(client, inputs, camera_as_json):
    fields = ({"camera": json.dumps(inputs["camera"])} if camera_as_json
              else camera_fields(inputs["camera"]))
    response = post(client, {"image": ("a.jpg", inputs["jpeg"]),
                             "depth": ("a_depth.png", inputs["depth"])}, fields,
                    query=f"{LOW_CONF}&kpt_conf=0")
    assert response.status_code == 200, response.text
    record = response.json()
    VALIDATOR.validate(record)
    assert record["shoots"]
    assert all(isinstance(shoot["pose_3d"], dict) for shoot in record["shoots"])
    points = [s["picking_point_3d_mm"] for s in record["shoots"] if s["picking_point_3d_mm"]]
    assert points, "some picking points fall inside the image and get a depth"
    assert all(z > 0 for _, _, z in points)


def test_a_large_jpeg_is_decoded_reduced_and_answered_in_file_pixels(monkeypatch, inputs):
    decoded, decode = [], app_module.decode_image_at_least

    def spy(data, source, side, max_pixels):
        image, size = decode(data, source, side, max_pixels)
        decoded.append(image.shape)
        return image, size

    monkeypatch.setattr(app_module, "decode_image_at_least", spy)
    box = (256, 192, 512, 448)  # on 8 x 8 blocks
    client = TestClient(create_app(WhiteSquareBackend(128), max_pixels=1_000_000))
    camera = {"fx": 600.0, "fy": 600.0, "cx": 512.0, "cy": 384.0}
    files = {"image": ("big.jpg", encode(square_image(1024, 768, box))),
             "depth": ("big.png", encode(np.full((768, 1024), 500, np.uint16), ".png"))}
    response = post(client, files, camera_fields(camera), query="kpt_conf=0")
    assert response.status_code == 200, response.text
    assert decoded == [(96, 128, 3)]  # 1/8 of the file: the input size, 128
    record = response.json()
    assert (record["width"], record["height"]) == (1024, 768)
    (shoot,) = record["shoots"]
    np.testing.assert_allclose(shoot["box"], box, atol=8 + 1e-6)  # a letterbox pixel
    assert shoot["picking_point_3d_mm"][2] == pytest.approx(500)
    files["depth"] = ("small.png", encode(np.full((96, 128), 500, np.uint16), ".png"))
    response = post(client, files, camera_fields(camera))
    assert response.status_code == 400
    assert "depth map is 128x96 but the image is 1024x768" in response.json()["detail"]


def bad_requests(inputs: dict[str, Any]) -> list[tuple[str, dict, dict | None, str, int]]:
    """(case, files, fields, query, expected status) of every kind of bad input."""
    image = ("a.jpg", inputs["jpeg"])
    depth = ("d.png", inputs["depth"])
    camera = camera_fields(inputs["camera"])
    return [
        ("no image field", {"picture": image}, None, "", 422),
        ("image as text", {}, {"image": "not a file"}, "", 422),
        ("empty file", {"image": ("a.jpg", b"")}, None, "", 400),
        ("garbage bytes", {"image": ("a.jpg", bytes(range(256)) * 4)}, None, "", 415),
        ("text file", {"image": ("a.txt", b"hello, world\n")}, None, "", 415),
        ("truncated JPEG", {"image": ("a.jpg", inputs["truncated_jpeg"])}, None, "", 400),
        ("truncated PNG", {"image": ("a.png", inputs["truncated_png"])}, None, "", 400),
        ("oversized image", {"image": ("a.png", inputs["oversized"])}, None, "", 413),
        ("too many pixels", {"image": ("a.jpg", encode(np.zeros((300, 400, 3), np.uint8)))},
         None, "", 413),
        ("too many pixels, BMP", {"image": ("a.bmp", encode(np.zeros((300, 400), np.uint8),
                                                             ".bmp"))}, None, "", 413),
        ("conf above 1", {"image": image}, None, "conf=1.5", 422),
        ("kpt_conf below 0", {"image": image}, None, "kpt_conf=-0.1", 422),
        ("conf not a number", {"image": image}, None, "conf=high", 422),
        ("colour depth", {"image": image, "depth": ("d.png", inputs["colour_depth"])}, camera,
         "", 400),
        ("depth of another size", {"image": image, "depth": ("d.png", inputs["small_depth"])},
         camera, "", 400),
        ("truncated depth", {"image": image, "depth": ("d.png", inputs["depth"][:-50])}, camera,
         "", 400),
        ("depth not an image", {"image": image, "depth": ("d.png", b"\x00" * 64)}, camera, "",
         415),
        ("depth without camera", {"image": image, "depth": depth}, None, "", 400),
        ("camera without depth", {"image": image}, camera, "", 400),
        ("camera lacks cy", {"image": image, "depth": depth},
         {k: v for k, v in camera.items() if k != "cy"}, "", 400),
        ("camera JSON lacks keys", {"image": image, "depth": depth},
         {"camera": json.dumps({"fx": 100.0})}, "", 400),
        ("camera not JSON", {"image": image, "depth": depth}, {"camera": "{fx: 1"}, "", 400),
        ("camera JSON not an object", {"image": image, "depth": depth}, {"camera": "[1, 2]"},
         "", 400),
        ("fx not a number", {"image": image, "depth": depth}, {**camera, "fx": "wide"}, "", 400),
        ("fx infinite", {"image": image, "depth": depth}, {**camera, "fx": "inf"}, "", 400),
        ("fx negative", {"image": image, "depth": depth}, {**camera, "fx": "-5"}, "", 400),
        ("camera both ways", {"image": image, "depth": depth},
         {**camera, "camera": json.dumps(inputs["camera"])}, "", 400),
        ("camera of another size", {"image": image, "depth": depth},
         {"camera": json.dumps({**inputs["camera"], "width": 640, "height": 480})}, "", 400),
        ("camera depth_unit unknown", {"image": image, "depth": depth},
         {"camera": json.dumps({**inputs["camera"], "depth_unit": "inch"})}, "", 400),
    ]


# The case names, for the test ids (built from placeholder inputs).
CASES = [case[0] for case in bad_requests(defaultdict(bytes, camera={}))]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_gets_a_4xx_with_a_json_message(client, inputs, case):
    _, files, fields, query, status = next(c for c in bad_requests(inputs) if c[0] == case)
    response = post(client, files, fields, query)
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert detail and "Traceback" not in response.text


def test_messages_name_the_problem(client, inputs):
    image = ("a.jpg", inputs["jpeg"])
    truncated = post(client, {"image": ("a.jpg", inputs["truncated_jpeg"])})
    assert "truncated" in truncated.json()["detail"]
    sized = post(client, {"image": image, "depth": ("d.png", inputs["small_depth"])},
                 camera_fields(inputs["camera"])).json()["detail"]
    assert "80x60" in sized and "160x120" in sized
    assert "cy" in post(client, {"image": image, "depth": ("d.png", inputs["depth"])},
                        {"fx": "1", "fy": "1", "cx": "1"}).json()["detail"]


def test_empty_body_is_400(client):
    for headers in ({}, {"content-type": "multipart/form-data; boundary=x"}):
        response = client.post("/v1/predict", content=b"", headers=headers)
        assert response.status_code == 400, response.text
        assert "empty" in response.json()["detail"]


def test_body_over_the_limit_is_413_before_and_while_reading(client):
    body = b"x" * (3 * MAX_BYTES)
    headers = {"content-type": "multipart/form-data; boundary=x"}
    response = client.post("/v1/predict", content=body, headers=headers)
    assert response.status_code == 413 and "limit" in response.json()["detail"]

    def chunked():  # no Content-Length: the bytes are counted as they arrive
        yield b'--x\r\nContent-Disposition: form-data; name="image"; filename="a"\r\n\r\n'
        for _ in range(6):
            yield b"x" * 100_000

    response = client.post("/v1/predict", content=chunked(), headers=headers)
    assert response.status_code == 413 and "limit" in response.json()["detail"]


def test_unexpected_errors_are_json_without_traceback(inputs):
    class Broken:
        imgsz = 128

        def __call__(self, images: np.ndarray) -> np.ndarray:
            raise RuntimeError("out of memory")

    client = TestClient(create_app(Broken()))
    response = post(client, {"image": ("a.jpg", inputs["jpeg"])})
    assert response.status_code == 500
    assert response.json() == {"detail": "internal error: the prediction failed"}
    assert client.get("/v1/model").json()["backend"] == "onnx"


@pytest.mark.parametrize("kwargs", [{"conf": 1.5}, {"kpt_conf": -1}, {"max_bytes": 0}])
def test_create_app_checks_its_arguments(backend, kwargs):
    with pytest.raises(ValueError):
        create_app(backend, **kwargs)


# --- a real server under a burst -------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def send(port: int, method: str, path: str, body: bytes = b"",
         content_type: str | None = None) -> tuple[int, bytes]:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    try:
        headers = {"Content-Type": content_type} if content_type else {}
        connection.request(method, path, body=body or None, headers=headers)
        response = connection.getresponse()
        return response.status, response.read()
    finally:
        connection.close()


class Counting:
    """A backend wrapper that records the most forward passes running at once."""

    def __init__(self, backend: TorchBackend) -> None:
        self.backend, self.imgsz = backend, backend.imgsz
        self.active = self.most = self.calls = 0
        self.guard = threading.Lock()

    def __call__(self, images: np.ndarray) -> np.ndarray:
        with self.guard:
            self.active, self.calls = self.active + 1, self.calls + 1
            self.most = max(self.most, self.active)
        try:
            time.sleep(0.002)  # widen the window in which a second forward could start
            return self.backend(images)
        finally:
            with self.guard:
                self.active -= 1


def test_real_server_survives_a_burst_of_good_and_junk_requests(backend, inputs):
    counting = Counting(backend)
    app = create_app(counting, max_bytes=MAX_BYTES, max_pixels=MAX_PIXELS)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
            time.sleep(0.05)
        assert send(port, "GET", "/health") == (200, b'{"status":"ok"}')

        images = [encode(generate_scene(i, size=SIZE).image) for i in range(4)]
        camera = camera_fields(inputs["camera"])
        good = [({"image": (f"s{i}.jpg", data)}, None) for i, data in enumerate(images)]
        good.append(({"image": ("s0.jpg", images[0]), "depth": ("d.png", inputs["depth"])},
                     camera))
        junk = [({"image": ("e.jpg", b"")}, None),
                ({"image": ("g.jpg", b"\x13\x37" * 500)}, None),
                ({"image": ("t.jpg", inputs["truncated_jpeg"])}, None),
                ({"image": ("o.png", inputs["oversized"])}, None),
                ({"image": ("s.jpg", images[1]), "depth": ("d.png", inputs["small_depth"])},
                 camera),
                ({"picture": ("p.jpg", images[2])}, None)]
        plan = [(good[i % len(good)], True) if i % 2 == 0 else (junk[i // 2 % len(junk)], False)
                for i in range(200)]

        def request(item: tuple[tuple[dict, dict | None], bool]) -> tuple[int, bytes, bool]:
            (files, fields), is_good = item
            body, content_type = multipart(files, fields)
            return (*send(port, "POST", "/v1/predict?conf=0.01", body, content_type), is_good)

        start = time.monotonic()
        with ThreadPoolExecutor(max_workers=48) as pool:
            answers = list(pool.map(request, plan))
        elapsed = time.monotonic() - start

        statuses = [status for status, _, _ in answers]
        assert not [s for s in statuses if s >= 500], f"5xx answers: {statuses}"
        for status, body, is_good in answers:
            if is_good:
                assert status == 200, body
                VALIDATOR.validate(json.loads(body))
            else:
                assert 400 <= status < 500, body
                assert json.loads(body)["detail"]
        assert send(port, "GET", "/health") == (200, b'{"status":"ok"}')
        assert counting.calls == 100 and counting.most == 1, "forwards must not overlap"
        assert elapsed < 120, f"200 requests took {elapsed:.1f} s"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
    assert not thread.is_alive()
