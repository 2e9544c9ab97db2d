"""The HTTP prediction service: a FastAPI app around one loaded backend.

    GET  /health      {"status": "ok"}
    GET  /v1/model    name, version, imgsz, classes, keypoints, class_keypoints, backend
    POST /v1/predict  multipart: ``image`` (file); optional ``depth`` (file: single-channel
                      16-bit PNG in mm, the image's size) with the camera intrinsics as fields
                      ``fx``, ``fy``, ``cx``, ``cy`` or one JSON field ``camera``; query
                      ``conf``, ``kpt_conf`` (0-1). Answers ``Results.to_dict()`` of the image.

Bad input gets a 4xx with ``{"detail": ...}``, never a traceback. Sizes (413): ``max_bytes``
caps each uploaded file, read in chunks; the whole body (image, depth map, fields) may be
``2 * max_bytes + 64 KiB``, checked by its Content-Length before reading and by counting the
bytes as they arrive. ``max_pixels`` caps the image, checked from its header before decoding
(every format: :mod:`yolopc.data.imageio`).

Decoding: a JPEG at least twice the model's input size is decoded at 1/2, 1/4 or 1/8 scale
(libjpeg's DCT scaling), as ``yolopc predict`` does without ``--save-img``; the answer's boxes,
keypoints, ``width`` and ``height`` are in the file's pixels all the same, and a depth map must
have the file's size.

Truncation: OpenCV may decode a cut JPEG without an error (by build and version; the missing
rows come out grey), so each file's framing is checked first: a JPEG must end with its EOI
marker ``FFD9`` (trailing NUL padding allowed), a PNG with its ``IEND`` chunk, a WebP or BMP
must be as long as its header says; TIFF is left to the decoder. Other formats get 415.

Concurrency: ``/v1/predict`` is a sync endpoint, so it runs in the server's thread pool; the
decoding and the forward pass hold one lock, so a burst of requests queues for the model
instead of running many forwards (and holding many decoded images) at once.
"""

import json
import logging
import math
import threading
from typing import Annotated, Any

import numpy as np
from fastapi import FastAPI, File, Form, HTTPException, Query, Request, UploadFile
from fastapi.responses import JSONResponse
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from yolopc import __version__, schema
from yolopc.data.imageio import (
    ImageReadError,
    ImageTooLargeError,
    decode_image_at_least,
    decode_unchanged,
)
from yolopc.inference.predictor import Backend, Predictor, TorchBackend
from yolopc.pose.depth import DEPTH_UNIT_SCALE, check_intrinsics

LOG = logging.getLogger("yolopc.serve")
CHUNK = 1 << 20
FORM_OVERHEAD = 64 * 1024
CAMERA_KEYS = ("fx", "fy", "cx", "cy")
QUERY_PARAMETERS = frozenset({"conf", "kpt_conf"})
"""The query parameters of ``/v1/predict``; any other is answered 422, not ignored."""
FORMATS = "JPEG, PNG, WebP, BMP or TIFF"
_SIGNATURES = ((b"\xff\xd8\xff", "jpeg"), (b"\x89PNG\r\n\x1a\n", "png"), (b"BM", "bmp"),
               (b"II*\x00", "tiff"), (b"MM\x00*", "tiff"))

Probability = Annotated[float | None, Query(ge=0.0, le=1.0)]
TextField = Annotated[str | None, Form()]


def _sniff(data: bytes) -> str | None:
    """The image format from the file's signature, or None."""
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return next((kind for magic, kind in _SIGNATURES if data.startswith(magic)), None)


def _is_complete(data: bytes, kind: str) -> bool:
    """Whether the file holds its whole stream (see the module docstring)."""
    if kind == "jpeg":
        return data.rstrip(b"\x00").endswith(b"\xff\xd9")
    if kind == "png":
        return data[-8:-4] == b"IEND"
    if kind == "webp":
        return len(data) >= 8 + int.from_bytes(data[4:8], "little")
    if kind == "bmp":
        return len(data) >= int.from_bytes(data[2:6], "little")
    return True


def _check_pixels(what: str, width: int, height: int, max_pixels: int) -> None:
    if width * height > max_pixels:
        raise HTTPException(413, f"{what} is {width}x{height} = {width * height} pixels, over "
                                 f"the limit of {max_pixels}")


def _decode(data: bytes, what: str, max_pixels: int, side: int | None = None
            ) -> tuple[np.ndarray, tuple[int, int]]:
    """Check the file's format, framing and size, then decode it. An image (``side`` given):
    (h, w, 3) uint8 BGR, a large JPEG at a reduced scale whose long side is still >= ``side``
    (:func:`~yolopc.data.imageio.decode_image_at_least`); a depth map (``side`` None): the
    stored array, any depth and channels. The size comes from the header and is checked before
    anything is decoded (:func:`~yolopc.data.imageio.check_size`). Returns the array and the
    file's (width, height)."""
    kind = _sniff(data)
    if kind is None:
        raise HTTPException(415, f"{what}: not an image in a supported format ({FORMATS})")
    if not _is_complete(data, kind):
        raise HTTPException(400, f"{what}: truncated {kind.upper()} file")
    try:
        if side is None:
            decoded = decode_unchanged(data, what, max_pixels)
            size = (decoded.shape[1], decoded.shape[0])
        else:
            decoded, size = decode_image_at_least(data, what, side, max_pixels)
    except ImageTooLargeError as error:
        raise HTTPException(413, str(error)) from None
    except ImageReadError:
        raise HTTPException(400, f"{what}: not a readable {kind.upper()} image") from None
    _check_pixels(what, *size, max_pixels)
    return decoded, size


def _read(upload: UploadFile, what: str, max_bytes: int) -> bytes:
    """An uploaded file's bytes, read in chunks: 413 once past ``max_bytes``, 400 when empty."""
    too_large = HTTPException(413, f"{what} is over the limit of {max_bytes} bytes")
    if upload.size is not None and upload.size > max_bytes:
        raise too_large
    chunks, total = [], 0
    while chunk := upload.file.read(CHUNK):
        total += len(chunk)
        if total > max_bytes:
            raise too_large
        chunks.append(chunk)
    if not total:
        raise HTTPException(400, f"{what} is empty")
    return b"".join(chunks)


def _number(key: str, value: Any) -> float:
    try:
        if isinstance(value, bool):
            raise TypeError
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number):
        raise HTTPException(400, f"camera {key} must be a finite number, got {value!r}")
    return number


def _camera(fields: dict[str, str | None], text: str | None) -> dict[str, Any] | None:
    """Pinhole intrinsics from the form fields or the ``camera`` JSON field (None: neither)."""
    given = {key: value for key, value in fields.items() if value is not None}
    if text is not None and given:
        raise HTTPException(400, "give the camera as JSON or as fields fx, fy, cx, cy, not both")
    raw: Any = given
    if text is not None:
        try:
            raw = json.loads(text)
        except (ValueError, RecursionError):
            raise HTTPException(400, "camera: not valid JSON (or nested too deeply)") from None
        if not isinstance(raw, dict):
            raise HTTPException(400, "camera: expected a JSON object with fx, fy, cx, cy")
    elif not given:
        return None
    missing = [key for key in CAMERA_KEYS if key not in raw]
    if missing:
        raise HTTPException(400, f"camera lacks {', '.join(missing)} (needs fx, fy, cx, cy)")
    try:
        camera: dict[str, Any] = dict(zip(CAMERA_KEYS, check_intrinsics(raw)))
    except ValueError as error:
        raise HTTPException(400, str(error)) from None
    unit = raw.get("depth_unit", "mm")
    if not isinstance(unit, str) or unit not in DEPTH_UNIT_SCALE:
        raise HTTPException(400, f"camera depth_unit must be one of {', '.join(DEPTH_UNIT_SCALE)}")
    camera["depth_unit"] = unit
    camera.update({key: int(_number(key, raw[key])) for key in ("width", "height") if key in raw})
    return camera


def _check_depth(depth: np.ndarray, image_size: tuple[int, int], camera: dict[str, Any]) -> None:
    """400 unless the depth map is single-channel and of the image's (width, height), as is the
    camera."""
    if depth.ndim != 2:
        raise HTTPException(400, f"depth: expected a single-channel map, got {depth.ndim} "
                                 f"dimensions {list(depth.shape)}")
    (width, height), (depth_h, depth_w) = image_size, depth.shape
    if (depth_w, depth_h) != (width, height):
        raise HTTPException(400, f"depth map is {depth_w}x{depth_h} but the image is "
                                 f"{width}x{height} (width x height)")
    cam_size = (camera.get("width", width), camera.get("height", height))
    if cam_size != (width, height):
        raise HTTPException(400, f"camera is {cam_size[0]}x{cam_size[1]} but the image is "
                                 f"{width}x{height}")


class _BodyLimit:
    """413 for a predict body over ``limit`` bytes: by its Content-Length before reading it,
    else by counting the bytes as they arrive."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != "/v1/predict":
            return await self.app(scope, receive, send)
        too_large = f"request body over the limit of {self.limit} bytes"
        length = Headers(scope=scope).get("content-length", "")
        if length.isdigit() and int(length) > self.limit:
            return await JSONResponse({"detail": too_large}, 413)(scope, receive, send)
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.limit:  # FastAPI re-raises an HTTPException from body parsing
                raise HTTPException(413, too_large)
            return message

        await self.app(scope, counted, send)


def create_app(backend: Backend, conf: float = 0.25, kpt_conf: float = 0.5, iou: float = 0.45,
               max_bytes: int = 20 * 2**20, model_name: str = "yolopc",
               max_pixels: int = 50_000_000) -> FastAPI:
    """The service around ``backend``; ``conf``/``kpt_conf`` are the defaults of the query
    parameters, ``max_bytes`` caps each uploaded file and ``max_pixels`` each decoded image."""
    for name, value in (("conf", conf), ("kpt_conf", kpt_conf), ("iou", iou)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    if max_bytes < 1 or max_pixels < 1:
        raise ValueError("max_bytes and max_pixels must be positive")
    app = FastAPI(title="yolopc", version=__version__,
                  description="Tea shoot detection, grading and pose estimation.")
    body_limit = 2 * max_bytes + FORM_OVERHEAD
    app.add_middleware(_BodyLimit, limit=body_limit)
    lock = threading.Lock()
    default_conf, default_kpt_conf = conf, kpt_conf

    @app.get("/health")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/v1/model")
    async def model() -> dict[str, Any]:
        return {"name": model_name, "version": __version__, "imgsz": int(backend.imgsz),
                "classes": list(schema.CLASS_NAMES), "keypoints": list(schema.KEYPOINT_NAMES),
                "class_keypoints": {c: list(k) for c, k in schema.CLASS_KEYPOINTS.items()},
                "backend": "torch" if isinstance(backend, TorchBackend) else "onnx",
                "defaults": {"conf": conf, "kpt_conf": kpt_conf, "iou": iou},
                "limits": {"max_bytes": max_bytes, "max_pixels": max_pixels}}

    def run(image: UploadFile, depth: UploadFile | None, camera: dict[str, Any] | None,
            conf: float, kpt_conf: float) -> dict[str, Any]:
        data = _read(image, "image", max_bytes)
        depth_data = _read(depth, "depth", max_bytes) if depth is not None else None
        if depth_data is not None and camera is None:
            raise HTTPException(400, "depth needs the camera intrinsics (fx, fy, cx, cy)")
        if camera is not None and depth_data is None:
            raise HTTPException(400, "camera intrinsics need a depth map (field depth)")
        name = image.filename or "upload"
        predictor = Predictor(backend, conf=conf, iou=iou, kpt_conf=kpt_conf, keep_images=False)
        with lock:  # one decode and forward at a time, whatever the number of requests
            frame, size = _decode(data, "image", max_pixels, side=predictor.imgsz)
            depths = None
            if depth_data is not None and camera is not None:  # both or neither, checked above
                depths = [_decode(depth_data, "depth", max_pixels)[0]]
                _check_depth(depths[0], size, camera)
            result = predictor.predict_arrays([frame], [name], depths, camera, sizes=[size])[0]
        return result.to_dict()

    @app.post("/v1/predict", response_model=None)
    def predict(request: Request,
                image: Annotated[UploadFile | None, File(description="the photo")] = None,
                depth: Annotated[UploadFile | None, File(description="16-bit PNG, mm")] = None,
                camera: TextField = None, fx: TextField = None, fy: TextField = None,
                cx: TextField = None, cy: TextField = None,
                conf: Probability = None, kpt_conf: Probability = None,
                ) -> dict[str, Any] | JSONResponse:
        """The shoots of one uploaded image (see the module docstring)."""
        unknown = sorted(set(request.query_params) - QUERY_PARAMETERS)
        if unknown:
            raise HTTPException(422, f"unknown query parameter {', '.join(unknown)}; "
                                     f"/v1/predict takes {', '.join(sorted(QUERY_PARAMETERS))}")
        if image is None:
            if request.headers.get("content-length") == "0":
                raise HTTPException(400, "empty request body: send the multipart field image")
            raise HTTPException(422, "missing the multipart file field image")
        try:
            intrinsics = _camera({"fx": fx, "fy": fy, "cx": cx, "cy": cy}, camera)
            return run(image, depth, intrinsics, conf if conf is not None else default_conf,
                       kpt_conf if kpt_conf is not None else default_kpt_conf)
        except HTTPException:
            raise
        except Exception:
            LOG.exception("prediction failed for %s", image.filename)
            return JSONResponse({"detail": "internal error: the prediction failed"}, 500)

    return app
