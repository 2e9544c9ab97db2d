"""Ultralytics pose models as offline peers for the benchmarks (the ``peers`` extra).

:func:`offline_ultralytics` must run before ``ultralytics`` is first imported: it keeps it from
reaching the network (offline flags, no auto-install) and gives it a settings folder that
already holds the ``Arial.ttf`` it would otherwise download. :func:`peer_model` builds a pose
model from its YAML, so no weights are needed, with our 2 classes and 6 keypoint slots.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
from pathlib import Path

import torch

PEERS = ("yolov8n-pose", "yolov8s-pose", "yolo26n-pose")
"""Ultralytics models the benchmarks know; any ``*-pose`` name with a YAML works."""


def offline_ultralytics() -> None:
    """Keep Ultralytics from reaching the network: offline flags and a local font.

    Its settings folder, shared by every benchmark process, is ``yolopc-ultralytics`` in the
    temporary directory, unless ``YOLO_CONFIG_DIR`` is set already.
    """
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "0")
    os.environ.setdefault("YOLO_VERBOSE", "False")
    if "YOLO_CONFIG_DIR" not in os.environ:
        import matplotlib

        folder = Path(tempfile.gettempdir()) / "yolopc-ultralytics"
        folder.mkdir(exist_ok=True)
        if not (folder / "Arial.ttf").exists():
            font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
            shutil.copyfile(font, folder / "Arial.ttf")
        os.environ["YOLO_CONFIG_DIR"] = str(folder)


def is_peer(name: str) -> bool:
    """Whether ``name`` is an Ultralytics model rather than a yolopc preset."""
    return name in PEERS or name.endswith("-pose")


def peer_model(name: str, train: bool = False) -> torch.nn.Module:
    """``name``'s Ultralytics ``PoseModel`` from its YAML (2 classes, 6 keypoints, random init).

    With ``train``, the model is in training mode and carries Ultralytics' default
    hyperparameters as ``model.args`` (what its trainer attaches, and what ``model.loss(batch)``
    reads: the box, cls, dfl, pose and kobj gains). No ``kpt_oks_sigmas`` is set, so its keypoint
    loss uses its default for custom keypoints, 1/6 per slot, as when it trains on our datasets.
    """
    offline_ultralytics()
    from ultralytics.cfg import get_cfg
    from ultralytics.nn.tasks import PoseModel
    from ultralytics.utils import DEFAULT_CFG

    model = PoseModel(f"{name}.yaml", nc=2, data_kpt_shape=(6, 3), verbose=False)
    if not train:
        return model.eval()
    model.args = get_cfg(DEFAULT_CFG)
    return model.train()


def ultralytics_predictions(weights: Path, images: Path, imgsz: int, conf: float = 0.001,
                            iou: float = 0.65, max_det: int = 300) -> dict:
    """File name -> ``yolopc.metrics.Detections`` (original pixels) of an Ultralytics pose
    checkpoint on every image of a folder."""
    import numpy as np
    from ultralytics import YOLO

    from yolopc.detections import Detections

    model = YOLO(str(weights))
    found = {}
    for result in model.predict(source=str(images), imgsz=imgsz, conf=conf, iou=iou,
                                max_det=max_det, device="cpu", stream=True, verbose=False):
        boxes = result.boxes
        keypoints = (result.keypoints.data.numpy() if result.keypoints is not None
                     else np.zeros((0, 6, 3)))
        found[Path(result.path).name] = Detections(
            classes=boxes.cls.numpy().astype(np.int64).reshape(-1),
            scores=boxes.conf.numpy().astype(np.float64).reshape(-1),
            boxes=boxes.xyxy.numpy().astype(np.float64).reshape(-1, 4),
            keypoints=keypoints.astype(np.float64).reshape(-1, 6, 3))
    return found


def score_split(predictions: dict, data: Path, split: str = "test") -> dict:
    """yolopc's metrics of ``predictions`` (file name -> ``Detections``, original pixels)
    against a split's COCO file, with the dataset's OKS sigmas."""
    from yolopc.data.formats import load_dataset_yaml
    from yolopc.metrics import Detections, Evaluator, load_coco_ground_truth

    info = load_dataset_yaml(Path(data))
    evaluator = Evaluator(sigmas=info.eval_oks_sigmas, max_detections=300)
    for image in load_coco_ground_truth(info.coco_path(split)).values():
        evaluator.update(image.shoots, predictions.get(image.file_name, Detections()),
                         image_id=image.file_name, lighting=image.lighting)
    return evaluator.compute()


def own_peak_rss_mib() -> float:
    """This process's peak resident set size, MiB.

    ``VmHWM`` where Linux has it: ``getrusage``'s ``ru_maxrss`` survives ``execve``, so in a
    subprocess it is at least the RSS of the parent that started it.
    """
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
