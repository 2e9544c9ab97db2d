"""The Python API: ``YOLOPC``, one object that holds a network and what it needs to run.

    >>> from yolopc import YOLOPC
    >>> model = YOLOPC.from_preset("yolo-pc-n")
    >>> model.info()["params"]
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from yolopc import schema
from yolopc.inference.postprocess import FUSE_KEYPOINTS
from yolopc.models.checkpoint import (
    checkpoint_dict,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from yolopc.models.summary import model_info
from yolopc.models.yolo_pose import ModelConfig, YOLOPose, preset


class YOLOPC:
    """A YOLO-PC network with its image size and the checkpoint it came from (if any)."""

    def __init__(self, model: YOLOPose, imgsz: int = 640,
                 checkpoint: dict[str, Any] | None = None, path: Path | None = None) -> None:
        self.model = model
        self.imgsz = imgsz
        self.checkpoint = checkpoint or {}
        self.path = path
        self._backend, self._backend_key = None, None  # predict's fused network, made once

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> YOLOPC:
        """A freshly initialised network, e.g. ``from_preset("yolo-pc-n")``; ``overrides`` set
        :class:`ModelConfig` fields (``anchors=...``, ``num_classes=...``)."""
        config = preset(name)
        if overrides:
            config = ModelConfig.from_dict({**config.to_dict(), **overrides})
        return cls(YOLOPose(config))

    @classmethod
    def load(cls, path: str | Path) -> YOLOPC:
        """Restore the exact network of a checkpoint written by yolopc."""
        checkpoint = load_checkpoint(Path(path))
        model = model_from_checkpoint(checkpoint, source=str(path))
        return cls(model, int(checkpoint.get("imgsz", 640)), checkpoint, Path(path))

    def save(self, path: str | Path, **extra: Any) -> Path:
        """Write a checkpoint (atomically) that :meth:`load` restores."""
        return save_checkpoint(Path(path), checkpoint_dict(self.model, self.imgsz, **extra))

    def info(self, imgsz: int | None = None) -> dict[str, Any]:
        """Parameters, GFLOPs, layer groups and output shapes (see ``models.summary``)."""
        return model_info(self.model, imgsz or self.imgsz)

    def train(self, data: str | Path, **settings: Any) -> Path:
        """Train this network on ``data`` (a dataset.yaml); ``settings`` are
        :class:`~yolopc.config.TrainConfig` fields. Returns the run folder; afterwards this
        object holds the best weights."""
        from yolopc.config import TrainConfig
        from yolopc.engine.fit import fit

        start = Path(settings.pop("project", "runs/train")) / ".start.pt"
        self.save(start)
        try:
            config = TrainConfig(data=str(data), weights=str(start), project=str(start.parent),
                                 **settings)
            run = fit(config)
        finally:
            start.unlink(missing_ok=True)
        best = run / "weights" / "best.pt"
        loaded = YOLOPC.load(best if best.exists() else run / "weights" / "last.pt")
        self.model, self.imgsz, self.checkpoint = loaded.model, loaded.imgsz, loaded.checkpoint
        self.path = loaded.path
        self._backend, self._backend_key = None, None
        return run

    def val(self, data: str | Path, split: str = "val", imgsz: int | None = None,
            batch: int = 16, device: str = "cpu", workers: int = 0, conf: float = 0.001,
            iou: float = 0.65, max_det: int = 300, progress: bool = True,
            depth: str | Path | None = None, camera: str | Path | None = None,
            agnostic: bool = True, fuse_keypoints: float = FUSE_KEYPOINTS) -> dict[str, Any]:
        """Box and pose metrics on a split of a dataset (docs/design.md section 4).

        agnostic: NMS across grades, one grade per shoot (False: within each grade);
        fuse_keypoints: above 0, the IoU above which candidates vote on a shoot's keypoints
        (:func:`~yolopc.inference.postprocess.postprocess_image`).

        depth, camera: the folder of the split's depth maps and the camera file, for the
        picking point's error in mm (default: the dataset's ``depth/{split}/`` and
        ``camera.json`` when it has them; see
        :func:`~yolopc.engine.evaluate.split_depth_maps`).
        """
        from yolopc.data.dataset import TeaShootDataset, build_dataloader
        from yolopc.device import select_device
        from yolopc.engine.evaluate import evaluate, split_depth_maps

        imgsz = imgsz or self.imgsz
        schema.check_imgsz(imgsz)
        dataset = TeaShootDataset(data, split, imgsz)
        depth_maps = split_depth_maps(dataset.info, split, depth, camera)
        loader = build_dataloader(dataset, batch, workers=workers)
        torch_device = select_device(device)
        self.model.to(torch_device)
        return evaluate(self.model, loader, torch_device, conf=conf, iou=iou, max_det=max_det,
                        sigmas=dataset.info.eval_oks_sigmas, progress=progress,
                        depth=depth_maps, agnostic=agnostic, fuse_keypoints=fuse_keypoints)

    def predict(self, source: Any, conf: float = 0.25, iou: float = 0.45, kpt_conf: float = 0.5,
                imgsz: int | None = None, device: str = "cpu", batch: int = 8,
                max_det: int = 300, depth: Any = None, camera: Any = None,
                stream: bool = False, dtype: str = "fp32", agnostic: bool = True,
                fuse_keypoints: float = FUSE_KEYPOINTS, tta: bool = False) -> Any:
        """Shoots, grades, keypoints and poses in images: a list of
        :class:`~yolopc.inference.results.Results`, one per image or video frame (an iterator
        with ``stream=True``).

        source: an image or video file, a folder, a glob, an (H, W, 3) uint8 BGR array, or a
        list of these. The first call makes a fused copy of the network that later calls
        reuse (rebuilt when ``self.model`` is another network, e.g. after :meth:`train`).
        depth: a folder of depth maps (``NAME_depth.png``, mm), or an (H, W)
        array for a single array source; camera: intrinsics (dict with fx, fy, cx, cy, or a
        camera.json path). Both are needed for 3D. dtype: ``fp32`` (default), ``bf16``,
        ``fp16`` (GPU) or ``auto`` (the faster of fp32 and the device's half type, timed once;
        see :class:`~yolopc.inference.predictor.TorchBackend`). agnostic, fuse_keypoints: the
        NMS across grades (default) and the keypoint vote, as in
        :class:`~yolopc.inference.predictor.Predictor`; tta: also predict on each image
        mirrored left to right (:class:`~yolopc.inference.tta.FlipAugmented`).
        """
        import numpy as np

        predictor = self.predictor(conf, iou, kpt_conf, imgsz, device, batch, max_det, dtype,
                                   agnostic, fuse_keypoints, tta)
        camera = _camera(camera)
        if isinstance(depth, np.ndarray):
            if not isinstance(source, np.ndarray):
                raise ValueError("a depth array goes with a single image array; for files "
                                 "pass the folder of their depth maps")
            return predictor.predict_arrays([source], depths=[depth], camera=camera)
        sources = [source] if isinstance(source, (str, Path, np.ndarray)) else list(source)
        results = predictor.stream(sources, depth=depth, camera=camera)
        return results if stream else list(results)

    def predictor(self, conf: float = 0.25, iou: float = 0.45, kpt_conf: float = 0.5,
                  imgsz: int | None = None, device: str = "cpu", batch: int = 8,
                  max_det: int = 300, dtype: str = "fp32", agnostic: bool = True,
                  fuse_keypoints: float = FUSE_KEYPOINTS, tta: bool = False) -> Any:
        """The :class:`~yolopc.inference.predictor.Predictor` that :meth:`predict` runs (the
        arguments are its), for streaming use such as
        ``TrackRun(model.predictor(conf=0.1)).stream("row.mp4")``."""
        from yolopc.inference.predictor import Predictor, TorchBackend
        from yolopc.inference.tta import FlipAugmented

        imgsz = imgsz or self.imgsz
        schema.check_imgsz(imgsz)
        key = (id(self.model), imgsz, device, dtype)
        if self._backend_key != key:  # the fused copy is made once, not on every call
            self._backend = TorchBackend(self.model, imgsz, device, dtype=dtype)
            self._backend_key = key
        backend = FlipAugmented(self._backend) if tta else self._backend
        return Predictor(backend, conf, iou, kpt_conf, max_det, batch,
                         agnostic=agnostic, fuse_keypoints=fuse_keypoints)

    def track(self, source: Any, conf: float = 0.1, iou: float = 0.45, kpt_conf: float = 0.5,
              imgsz: int | None = None, device: str = "cpu", batch: int = 8,
              depth: Any = None, camera: Any = None, tracker: str = "bytetrack",
              min_frames: int | None = None, **tracker_options: Any) -> Any:
        """Follow shoots across the frames of a video (or of a folder of frames): a
        :class:`~yolopc.track.run.TrackRun` whose ``results`` hold each frame's
        :class:`~yolopc.inference.results.Results` with ``track_ids``, and whose
        ``document()`` is the ``tracks.json`` summary (one entry per shoot, its grade by vote,
        its best view and picking point; counts per grade).

        conf: the lowest detection confidence handed to the tracker; tracker and
        ``tracker_options``: :class:`~yolopc.track.tracker.TrackerOptions` fields (``smooth``,
        ``lost_frames``...); min_frames: frames a track needs to be counted (default
        :data:`~yolopc.track.summary.MIN_TRACK_FRAMES`); depth, camera: as :meth:`predict`.
        A frame that cannot be read is skipped (its tracks go on) and named in ``errors``.
        """
        from yolopc.track.run import TrackRun
        from yolopc.track.summary import MIN_TRACK_FRAMES
        from yolopc.track.tracker import TrackerOptions

        options = TrackerOptions(tracker=tracker, kpt_conf=kpt_conf, **tracker_options)
        predictor = self.predictor(conf, iou, kpt_conf, imgsz, device, batch)
        run = TrackRun(predictor, options, min_frames or MIN_TRACK_FRAMES)
        sources = [source] if isinstance(source, (str, Path)) else list(source)
        return run.run(sources, depth=depth, camera=_camera(camera))

    def export(self, format: str = "onnx", path: str | Path | None = None,
               imgsz: int | None = None, dynamic: bool = False, opset: int = 17,
               int8: bool = False, data: str | Path | None = None,
               calib_images: int = 64, calib_method: str = "entropy",
               reduce_range: bool = True, float_modules: tuple[str, ...] | None = None) -> Path:
        """Write the network as ONNX (decoded head output; NMS stays outside) with the class
        names, keypoints, anchors and image size in its metadata. Default path: the
        checkpoint's, with ``.onnx``.

        With ``int8=True`` an int8 copy calibrated on ``calib_images`` train images of ``data``
        (ranges by ``calib_method``; 7-bit weights unless ``reduce_range=False``;
        ``float_modules`` left float besides the head, None: the neck) is written
        beside it (``NAME.int8.onnx``, see :mod:`yolopc.export.quantize`), and its path is
        returned."""
        if format != "onnx":
            raise ValueError(f"unknown export format {format!r}; supported: onnx")
        if int8 and data is None:
            raise ValueError("int8 export needs data: a dataset whose images calibrate it")
        from yolopc.export.onnx import export_onnx

        if path is None:
            path = self.path.with_suffix(".onnx") if self.path else Path("yolopc.onnx")
        written = export_onnx(self.model, Path(path), imgsz or self.imgsz, dynamic=dynamic,
                              opset=opset)
        if not int8:
            return written
        from yolopc.export.quantize import FLOAT_MODULES, quantize_onnx

        if float_modules is None:
            float_modules = FLOAT_MODULES
        return quantize_onnx(written, data, images=calib_images, method=calib_method,
                             reduce_range=reduce_range, float_modules=float_modules)


def _camera(camera: Any) -> dict[str, float] | None:
    """Intrinsics from a dict, or read from a camera.json path."""
    if camera is None or isinstance(camera, dict):
        return camera
    from yolopc.data.depth_maps import read_camera

    return read_camera(camera)
