"""The predictor: images in, :class:`~yolopc.inference.results.Results` out.

    >>> predictor = Predictor(load_backend("best.pt"), conf=0.25)
    >>> for result in predictor.stream(["photos/"]):
    ...     print(result.to_json())

Each frame is letterboxed exactly as the training loader does (resize the long side to
``imgsz``, centre on a grey square), batches of frames go through the network together, and
the post-processing of :mod:`yolopc.inference.postprocess` (the one ``yolopc val`` runs too)
keeps the shoots and maps them back to the frame's own pixels. Two backends give the same
decoded array ``(B, N, 5 + C + 3K)``:
:class:`TorchBackend` (a checkpoint) and ``OnnxPoseModel`` (an exported ``.onnx``, which needs
only numpy and onnxruntime). Nothing here imports torch unless the torch backend is chosen.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.depth_maps import find_depth, read_depth
from yolopc.data.formats import Shoots
from yolopc.data.transforms import pad_to_square, resize_long_side
from yolopc.inference.postprocess import FUSE_KEYPOINTS, postprocess_image, scale_to_original
from yolopc.inference.results import Results
from yolopc.inference.sources import Frame, Source, iter_frames


class Backend(Protocol):
    """A network that maps images (B, 3, S, S) float32 RGB 0-1 to decoded predictions.
    ``dynamic``: whether it runs at sizes other than ``imgsz``."""

    imgsz: int
    dynamic: bool

    def __call__(self, images: np.ndarray) -> np.ndarray: ...


DTYPES = ("auto", "half", "fp32", "bf16", "fp16")
"""Compute dtypes of the torch backend; ``half`` is the device's native half type, ``auto``
times it against fp32 once and keeps the faster."""


class TorchBackend:
    """A yolopc network in eval mode, fused (implicit layers and BatchNorm folded), its
    weights and inputs in channels-last memory layout (oneDNN's fast path on a CPU).

    dtype: ``fp32``; ``bf16`` (CPUs with AVX-512 BF16 or AMX, and GPUs); ``fp16`` (GPUs);
    ``half``: fp16 on a GPU, bf16 on a CPU; or ``auto``: fp32 and the half type the device runs
    natively (bf16 on such a CPU, fp16 on a GPU) run alternately on a few images at ``imgsz``
    and the faster is kept, the half type only when it is at least 10% faster in the median
    pair. The choice and its
    timings are in ``dtype`` and ``dtype_timings`` (milliseconds per image). The network runs in
    that dtype; decoding (boxes and keypoints in pixels) and the output always stay float32, and
    so do the anchors.
    """

    dynamic = True  # any multiple of 64 works

    def __init__(self, model: Any, imgsz: int, device: str = "cpu", fuse: bool = True,
                 dtype: str = "fp32") -> None:
        import copy

        import torch

        from yolopc.device import select_device
        from yolopc.export.onnx import DecodedOutput

        if dtype not in DTYPES:
            raise ValueError(f"unknown dtype {dtype!r}; choose one of {', '.join(DTYPES)}")
        self._torch = torch
        self._torch_dtypes = {"fp32": torch.float32, "bf16": torch.bfloat16,
                              "fp16": torch.float16}
        self.device = select_device(device)
        network = copy.deepcopy(model).float().eval()
        if fuse:
            network.fuse()
        self._float = DecodedOutput(network).to(self.device).eval()
        self._float.to(memory_format=torch.channels_last)
        self.imgsz = imgsz
        self.num_classes = int(network.config.num_classes)
        self.dtype_timings: dict[str, float] = {}
        if dtype == "half":
            dtype = "fp16" if self.device.type == "cuda" else "bf16"
        if dtype == "auto":
            self.dtype, self.network = self._fastest()
        else:
            self.dtype, self.network = dtype, self._in_dtype(dtype)

    def _in_dtype(self, dtype: str) -> Any:
        """The decoded network with its weights in ``dtype`` (anchors kept float32)."""
        if dtype == "fp32":
            return self._float
        if dtype == "fp16" and self.device.type == "cpu":
            raise ValueError("fp16 runs on a GPU; on a CPU use bf16")
        import copy

        half = copy.deepcopy(self._float).to(self._torch_dtypes[dtype])
        half.model.anchors = self._float.model.anchors.clone()
        return half

    def native_half(self) -> str | None:
        """The half dtype this device computes natively: fp16 on a GPU, bf16 on a CPU with
        AVX-512 BF16 or AMX (through oneDNN), else None."""
        if self.device.type == "cuda":
            return "fp16"
        try:
            supported = bool(self._torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            supported = False
        return "bf16" if supported else None

    def _fastest(self, runs: int = 5) -> tuple[str, Any]:
        """``(dtype, network)`` of the faster of fp32 and the native half type. After a warm-up
        of each, the two run alternately ``runs`` times, so that a busy machine slows both
        alike; the half type is kept when the median of its per-pair time ratios is under 0.9.
        ``dtype_timings`` holds each one's median milliseconds per image."""
        import time

        half = self.native_half()
        if half is None:
            return "fp32", self._float
        images = np.random.default_rng(0).random((1, 3, self.imgsz, self.imgsz), np.float32)
        candidates = {dtype: self._in_dtype(dtype) for dtype in ("fp32", half)}

        def timed(dtype: str) -> float:
            self.dtype, self.network = dtype, candidates[dtype]  # what __call__ runs
            start = time.perf_counter()
            self(images)
            return (time.perf_counter() - start) * 1000

        for dtype in candidates:  # warm-up: oneDNN builds its kernels on the first calls
            timed(dtype)
            timed(dtype)
        pairs = [(timed("fp32"), timed(half)) for _ in range(runs)]
        for i, dtype in enumerate(("fp32", half)):
            self.dtype_timings[dtype] = float(np.median([pair[i] for pair in pairs]))
        ratio = float(np.median([h / f for f, h in pairs]))
        chosen = half if ratio < 0.9 else "fp32"
        return chosen, candidates[chosen]

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """images (B, 3, S, S) float32 0-1 -> decoded predictions (B, N, 5 + C + 3K) float32."""
        torch = self._torch
        with torch.inference_mode():
            batch = torch.from_numpy(np.ascontiguousarray(images)).to(
                self.device, self._torch_dtypes[self.dtype])
            batch = batch.contiguous(memory_format=torch.channels_last)
            return self.network(batch).float().cpu().numpy()


def set_input_size(backend: Backend, imgsz: int | None, source: str | Path) -> None:
    """Run ``backend`` (loaded from ``source``) at ``imgsz`` px instead of its own size; a
    static ONNX model cannot, and sides must be multiples of 64. None keeps its size."""
    if not imgsz or imgsz == backend.imgsz:
        return
    if not backend.dynamic:
        raise ValueError(f"{source}: a static ONNX model runs at {backend.imgsz} px only; "
                         "export it with --dynamic or drop --imgsz")
    schema.check_imgsz(imgsz)
    backend.imgsz = imgsz


def load_backend(weights: str | Path, backend: str = "auto", device: str = "cpu",
                 threads: int | None = None, dtype: str = "fp32") -> Backend:
    """A backend for ``weights``: ``torch`` for a checkpoint (``.pt``), ``onnx`` for an
    exported model (float or int8). With ``backend="onnx"`` and a ``.pt``, the ``.onnx`` beside
    it is used. ``dtype`` is the torch backend's (see :class:`TorchBackend`); an ONNX model
    runs in the precision it was exported in."""
    weights = Path(weights)
    if backend == "auto":
        backend = "onnx" if weights.suffix.lower() == ".onnx" else "torch"
    if backend == "onnx":
        from yolopc.inference.onnx_runtime import OnnxPoseModel

        if dtype not in ("auto", "fp32"):
            raise ValueError(f"dtype {dtype}: an ONNX model runs in the precision it was exported "
                             "in (float, or int8 from `yolopc export --int8`); dtype is for the "
                             "torch backend")

        onnx_path = weights if weights.suffix.lower() == ".onnx" else weights.with_suffix(".onnx")
        if not onnx_path.is_file():
            raise FileNotFoundError(f"{onnx_path}: no ONNX model; write it with "
                                    f"`yolopc export --weights {weights} --format onnx`")
        providers = ["CUDAExecutionProvider", "CPUExecutionProvider"] if device != "cpu" else None
        return OnnxPoseModel(onnx_path, threads=threads, providers=providers)
    if backend != "torch":
        raise ValueError(f"unknown backend {backend!r}; choose torch or onnx")
    if weights.suffix.lower() == ".onnx":
        raise ValueError(f"{weights}: an ONNX file needs --backend onnx")
    import torch

    from yolopc.models.checkpoint import load_checkpoint, model_from_checkpoint

    if threads:
        torch.set_num_threads(threads)
    checkpoint = load_checkpoint(weights)
    model = model_from_checkpoint(checkpoint, source=str(weights))
    return TorchBackend(model, int(checkpoint.get("imgsz", 640)), device, dtype=dtype)


def letterbox_image(image: np.ndarray, imgsz: int) -> tuple[np.ndarray, tuple, tuple]:
    """(H, W, 3) uint8 BGR -> ((3, S, S) float32 RGB 0-1, ratio (x, y), pad (left, top))."""
    resized, _, ratio = resize_long_side(image, Shoots(), imgsz)
    square, _, pad = pad_to_square(resized, Shoots(), imgsz)
    rgb = cv2.cvtColor(square, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)
    return np.ascontiguousarray(rgb, np.float32) / 255.0, ratio, pad


class Predictor:
    """Runs a backend over images and returns :class:`Results` in the images' own pixels.

    conf: lowest shoot confidence; iou: NMS IoU; kpt_conf: keypoints below it count as
    missing for the pose; max_det: most shoots per image; batch: frames per forward pass;
    agnostic: NMS across grades, one grade per shoot (False: within each class);
    fuse_keypoints: candidates overlapping a shoot by more than this IoU vote on its keypoints
    (:func:`yolopc.inference.postprocess.fused_keypoints`; default ``FUSE_KEYPOINTS``, 0: its own);
    keep_images: keep each image in its ``Results`` (for plotting). Without them, a JPEG file
    at least twice the input size is decoded at 1/2, 1/4 or 1/8 scale (libjpeg's DCT scaling;
    its cost in accuracy is measured by ``benchmarks/reduced_decode.py``); results are in the
    file's own pixels either way.
    """

    def __init__(self, backend: Backend, conf: float = 0.25, iou: float = 0.45,
                 kpt_conf: float = 0.5, max_det: int = 300, batch: int = 8,
                 keep_images: bool = True, agnostic: bool = True,
                 fuse_keypoints: float = FUSE_KEYPOINTS) -> None:
        self.backend = backend
        self.agnostic, self.fuse_keypoints = agnostic, fuse_keypoints
        self.imgsz = int(backend.imgsz)
        self.conf, self.iou, self.kpt_conf, self.max_det = conf, iou, kpt_conf, max_det
        self.batch = max(1, int(batch))
        self.keep_images = keep_images

    def predict_arrays(self, images: list[np.ndarray], names: list[str] | None = None,
                       depths: list[np.ndarray | None] | None = None,
                       camera: Mapping[str, float] | None = None,
                       frames: list[int | None] | None = None,
                       sizes: list[tuple[int, int] | None] | None = None) -> list[Results]:
        """Predict on (H, W, 3) uint8 BGR images in one forward pass.

        sizes: per image, the (width, height) its results are given in when the image was
        decoded smaller than its source (None: the image's own)."""
        if not images:
            return []
        inputs, ratios, pads = zip(*(letterbox_image(image, self.imgsz) for image in images))
        outputs = self.backend(np.stack(inputs))
        results = []
        for i, (image, ratio, pad) in enumerate(zip(images, ratios, pads)):
            height, width = image.shape[:2]
            if sizes and sizes[i] is not None and sizes[i] != (width, height):
                # letterbox pixels per decoded pixel -> per source pixel
                ratio = (ratio[0] * width / sizes[i][0], ratio[1] * height / sizes[i][1])
                width, height = sizes[i]
            shoots = postprocess_image(outputs[i], self.conf, self.iou, self.max_det,
                                       agnostic=self.agnostic,
                                       fuse_keypoints=self.fuse_keypoints)
            results.append(Results(
                image=names[i] if names else f"array_{i}", width=width, height=height,
                shoots=scale_to_original(shoots, ratio, pad, width, height), kpt_conf=self.kpt_conf,
                frame=frames[i] if frames else None,
                depth=depths[i] if depths else None,
                camera=dict(camera) if camera is not None else None,
                original=image if self.keep_images else None))
        return results

    def stream(self, sources: Iterable[Source], depth: str | Path | None = None,
               camera: Mapping[str, float] | None = None,
               on_error: Any = None) -> Iterator[Results]:
        """Results frame by frame over files, folders, globs, videos and arrays.

        depth: a folder of depth maps (see :func:`find_depth`), used with ``camera``. Frames that
        cannot be read are passed to ``on_error(frame)`` (default: raise ``ValueError``), after
        the results of every frame before them.
        """
        pending: list[Frame] = []
        for frame in iter_frames(sources, None if self.keep_images else self.imgsz):
            if frame.error:
                yield from self._run(pending, depth, camera)  # results stay in frame order
                pending = []
                if on_error is None:
                    raise ValueError(frame.error)
                on_error(frame)
                continue
            pending.append(frame)
            if len(pending) == self.batch:
                yield from self._run(pending, depth, camera)
                pending = []
        yield from self._run(pending, depth, camera)

    def _run(self, frames: list[Frame], depth_dir: str | Path | None,
             camera: Mapping[str, float] | None) -> list[Results]:
        depths = None
        if depth_dir is not None and camera is not None:
            depths = []
            for frame in frames:
                found = find_depth(Path(depth_dir), frame.path) if frame.path else None
                size = frame.size or (frame.image.shape[1], frame.image.shape[0])
                depths.append(read_depth(found, size) if found else None)
        return self.predict_arrays([f.image for f in frames], [f.name for f in frames],
                                   depths, camera, [f.frame for f in frames],
                                   [f.size for f in frames])

    def __call__(self, sources: Source | Iterable[Source], **kwargs: Any) -> list[Results]:
        """All results as a list (use :meth:`stream` for long videos)."""
        if isinstance(sources, (str, Path, np.ndarray)):
            sources = [sources]
        return list(self.stream(sources, **kwargs))
