"""torchvision's Keypoint R-CNN as a peer, trained from scratch on a converted dataset.

The network is ``keypointrcnn_resnet50_fpn`` with no weights at all (nothing is downloaded;
the backbone's BatchNorm trains, as torchvision builds it without weights): 3 classes
(background, Bud1, Bud2) and the 6 keypoint slots. Its input is resized so that its longer
side is ``imgsz`` (as a YOLO letterbox), and its anchors are scaled from torchvision's 800 px
by ``imgsz / 800``, so a shoot meets the anchors it would meet at torchvision's own size.

- Data: a split's COCO file and its images; labels 1 Bud1, 2 Bud2; the keypoint slots a grade
  does not own are invisible (``v = 0``), so they get no loss; a random horizontal flip (tea
  keypoints swap nothing).
- Training: AdamW, a linear warm-up, then a cosine decay over the epochs or the time limit,
  whichever ends first; the gradient norm clipped at 10; a step with a non-finite loss is
  skipped. The last weights are kept (no validation: the budget goes to training).
- Predictions: :class:`yolopc.detections.Detections` in original pixels, the keypoint
  confidence the sigmoid of its heatmap maximum, the slots the grade does not own zeroed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchvision.models.detection import KeypointRCNN, keypointrcnn_resnet50_fpn
from torchvision.models.detection.anchor_utils import AnchorGenerator

from yolopc import schema
from yolopc.data.formats import load_dataset_yaml
from yolopc.data.imageio import read_image
from yolopc.detections import Detections
from yolopc.metrics import load_coco_ground_truth

OWNED = torch.tensor(schema.CLASS_KEYPOINT_MASK, dtype=torch.bool)
"""(classes, 6) the keypoint slots each grade owns."""


def build_keypointrcnn(imgsz: int, score_thresh: float = 0.001,
                       max_detections: int = 300) -> KeypointRCNN:
    """An untrained Keypoint R-CNN (ResNet-50 FPN) for 2 grades and 6 keypoint slots whose
    input's longer side is ``imgsz`` px; at evaluation it keeps detections scoring at least
    ``score_thresh``, at most ``max_detections`` per image."""
    scale = imgsz / 800
    sizes = tuple((max(4, round(32 * 2 ** level * scale)),) for level in range(5))
    anchors = AnchorGenerator(sizes, ((0.5, 1.0, 2.0),) * len(sizes))
    return keypointrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, num_classes=schema.NUM_CLASSES + 1,
        num_keypoints=schema.NUM_KEYPOINTS, min_size=imgsz, max_size=imgsz,
        rpn_anchor_generator=anchors, box_score_thresh=score_thresh,
        box_detections_per_img=max_detections)


def image_tensor(path: Path) -> torch.Tensor:
    """An image file as a (3, H, W) float32 RGB tensor in [0, 1]."""
    rgb = read_image(path)[:, :, ::-1].copy()
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255)


def target_of(shoots: Any) -> dict[str, torch.Tensor]:
    """torchvision's training target of one image's ``Shoots``: ``boxes`` (FloatTensor[N, 4],
    xyxy pixels), ``labels`` (Int64Tensor[N], 1 Bud1, 2 Bud2) and ``keypoints``
    (FloatTensor[N, 6, 3], ``(x, y, v)`` pixels, ``v = 0`` where the grade owns no slot).
    Boxes under a pixel wide or high are dropped (torchvision refuses them)."""
    boxes = torch.as_tensor(shoots.boxes, dtype=torch.float32).reshape(-1, 4)
    classes = torch.as_tensor(shoots.classes, dtype=torch.int64).reshape(-1)
    keypoints = torch.as_tensor(shoots.keypoints, dtype=torch.float32).reshape(
        -1, schema.NUM_KEYPOINTS, 3).clone()
    keypoints[..., 2] = torch.where(OWNED[classes] & (keypoints[..., 2] > 0), 1.0, 0.0)
    keypoints[..., :2] *= keypoints[..., 2:]
    keep = ((boxes[:, 2] - boxes[:, 0]) >= 1) & ((boxes[:, 3] - boxes[:, 1]) >= 1)
    return {"boxes": boxes[keep], "labels": classes[keep] + 1, "keypoints": keypoints[keep]}


def flipped(image: torch.Tensor, target: dict[str, torch.Tensor]
            ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The image and its target mirrored left to right (no keypoint swaps slots)."""
    width = image.shape[-1]
    boxes = target["boxes"].clone()
    boxes[:, [0, 2]] = width - target["boxes"][:, [2, 0]]
    keypoints = target["keypoints"].clone()
    keypoints[..., 0] = (width - keypoints[..., 0]) * keypoints[..., 2]
    return image.flip(-1), {**target, "boxes": boxes, "keypoints": keypoints}


def split_samples(data: Path, split: str) -> list[tuple[Path, int, Any]]:
    """(image path, COCO image id, ``Shoots``) of every image of a split's COCO file."""
    info = load_dataset_yaml(data)
    folder = info.image_dir(split)
    return [(folder / image.file_name, image_id, image.shoots)
            for image_id, image in load_coco_ground_truth(info.coco_path(split)).items()]


def learning_rate(step: int, progress: float, lr: float, warmup: int) -> float:
    """The rate at optimiser ``step`` with ``progress`` (0-1) of the budget spent: linear
    warm-up over ``warmup`` steps, then a cosine from ``lr`` down to ``lr / 100``."""
    ramp = min(1.0, (step + 1) / warmup) if warmup else 1.0
    cosine = 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))
    return lr * ramp * cosine


def train_keypointrcnn(data: Path, out: Path, imgsz: int = 320, batch: int = 4,
                       epochs: int = 30, minutes: float = 0.0, seed: int = 0,
                       lr: float = 1e-3, weight_decay: float = 1e-4, warmup: int = 100,
                       log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train a Keypoint R-CNN from scratch on the train split of ``data`` for ``epochs``, or
    until about ``minutes`` when that is above 0 (whichever ends first); save its weights to
    ``out/last.pt``. Returns ``model`` (in eval mode), ``weights``, ``recipe``,
    ``train_seconds``, ``steps``, ``skipped_steps`` and ``epochs`` (per epoch: ``epoch``,
    ``epoch_seconds``, ``seconds``, ``loss`` and each loss term, means over its steps)."""
    samples = split_samples(data, "train")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = build_keypointrcnn(imgsz).train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    limit = minutes * 60
    total_steps = epochs * math.ceil(len(samples) / batch)
    started = time.perf_counter()
    step = skipped = 0
    history: list[dict[str, Any]] = []
    for epoch in range(epochs):
        epoch_start = time.perf_counter()
        sums: dict[str, float] = {}
        counted = 0
        order = rng.permutation(len(samples))
        for first in range(0, len(order), batch):
            elapsed = time.perf_counter() - started
            progress = max(step / total_steps, elapsed / limit if limit else 0.0)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, progress, lr, warmup)
            images, targets = [], []
            for index in order[first:first + batch]:
                image, target = image_tensor(samples[index][0]), target_of(samples[index][2])
                if rng.random() < 0.5:
                    image, target = flipped(image, target)
                images.append(image)
                targets.append(target)
            losses = model(images, targets)
            loss = sum(losses.values())
            step += 1
            if not torch.isfinite(loss):
                skipped += 1
                optimizer.zero_grad(set_to_none=True)
                continue
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            optimizer.step()
            counted += 1
            for name, value in {"loss": loss, **losses}.items():
                sums[name] = sums.get(name, 0.0) + value.item()
            if limit and time.perf_counter() - started > limit:
                break
        now = time.perf_counter()
        record = {"epoch": epoch + 1, "epoch_seconds": round(now - epoch_start, 1),
                  "seconds": round(now - started, 1),
                  **{k: v / max(counted, 1) for k, v in sums.items()}}
        history.append(record)
        log(f"keypoint-rcnn: epoch {epoch + 1}  loss {record.get('loss', float('nan')):.4g}  "
            f"{record['epoch_seconds']:.0f} s")
        if limit and now - started > limit:
            break
    seconds = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    weights = out / "last.pt"
    torch.save(model.state_dict(), weights)
    recipe = {"optimizer": "AdamW", "lr0": lr, "weight_decay": weight_decay,
              "warmup_steps": warmup, "batch": batch}
    return {"model": model.eval(), "weights": str(weights), "recipe": recipe,
            "train_seconds": round(seconds, 1),
            "steps": step, "skipped_steps": skipped, "epochs": history}


@torch.no_grad()
def predict_keypointrcnn(model: KeypointRCNN, data: Path, split: str = "test"
                         ) -> dict[int, Detections]:
    """COCO image id -> the model's detections (original pixels, 6 keypoint slots, the slots
    the grade does not own zero) on every image of a split."""
    model.eval()
    found = {}
    for path, image_id, _ in split_samples(data, split):
        out = model([image_tensor(path)])[0]
        classes = (out["labels"] - 1).clamp(0, schema.NUM_CLASSES - 1)
        keypoints = out["keypoints"].clone()
        keypoints[..., 2] = torch.sigmoid(out["keypoints_scores"])
        keypoints *= OWNED[classes].unsqueeze(-1)
        found[image_id] = Detections(
            classes=classes.numpy().astype(np.int64),
            scores=out["scores"].numpy().astype(np.float64),
            boxes=out["boxes"].numpy().astype(np.float64).reshape(-1, 4),
            keypoints=keypoints.numpy().astype(np.float64).reshape(-1, schema.NUM_KEYPOINTS, 3))
    return found
