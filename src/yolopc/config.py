"""Training configuration: one dataclass, loadable from YAML, overridable with ``key=value``.

The full configuration is saved as ``config.yaml`` in every run folder, so a run can be
repeated or resumed exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from yolopc import schema
from yolopc.data.transforms import AugmentConfig
from yolopc.losses.config import LOSS_FIELDS, YOLOV7_LOSS, LossConfig


@dataclass
class TrainConfig:
    """Everything ``fit`` needs. Units: epochs, pixels, learning rates per step."""

    data: str = ""
    model: str = "yolo-pc-n"
    weights: str | None = None
    epochs: int = 100
    imgsz: int = 640
    batch: int = 16
    device: str = "cpu"
    workers: int = -1
    """Loader processes; -1 (auto): none on 2 or fewer cores, else half the cores, at most 8."""
    seed: int = 0
    name: str = "exp"
    project: str = "runs/train"
    exist_ok: bool = False
    resume: bool | str = False
    patience: int = 50
    time_limit: float = 0.0
    """Minutes of training (0: no limit; a resumed run counts the minutes already spent). After
    every epoch the epoch count is set to the one whose end comes nearest the limit at the mean
    epoch time so far (never above ``epochs``), so the learning-rate schedule still runs to its
    end."""
    # optimisation (yolopc.engine.optim): optimizer is auto, SGD or AdamW; recipe=yolov7
    # restores YOLOv7-pose's recipe (RECIPES).
    optimizer: str = "auto"
    lr0: float = 0.01
    lrf: float = 0.01
    momentum: float = 0.937
    weight_decay: float = 5e-4
    schedule: str = "linear"
    warmup_epochs: float = 3.0
    warmup_momentum: float = 0.8
    warmup_bias_lr: float = 0.1
    nbs: int = 16
    clip_grad: float = 10.0
    ema: bool = True
    ema_tau: float = 100.0
    """Optimiser steps over which the EMA decay ramps up (YOLOv5: 2000; the decay is
    0.9999 * (1 - exp(-steps / ema_tau))). A run much shorter than ema_tau averages little."""
    precise_bn: int = 4
    """Training batches (unaugmented, read once and kept) over which BatchNorm statistics are
    recomputed before each evaluation and save; 0 keeps the running averages."""
    bf16: bool = False
    amp: bool = True
    # loss (yolopc.losses.config.LossConfig: its defaults, its meanings)
    box_weight: float = LossConfig.box_weight
    obj_weight: float = LossConfig.obj_weight
    cls_weight: float = LossConfig.cls_weight
    kpt_weight: float = LossConfig.kpt_weight
    kpt_vis_weight: float = LossConfig.kpt_vis_weight
    kpt_l1_weight: float = LossConfig.kpt_l1_weight
    kpt_loss_sigmas: tuple[float, ...] = LossConfig.kpt_loss_sigmas
    kpt_sigma_final: float = 0.0
    """0: the OKS loss keeps ``kpt_loss_sigmas``; above 0, every slot's sigma narrows
    geometrically epoch by epoch from its ``kpt_loss_sigmas`` value to this one at the last
    epoch."""
    anchor_t: float = LossConfig.anchor_t
    anchor_bpr: float = 0.98
    """Re-fit the anchors when their best possible recall is below this (YOLOv5: 0.98); above
    1, always fit them to the training boxes."""
    assigner: str = LossConfig.assigner
    obj_target: str = LossConfig.obj_target
    gain_scaling: bool = False
    """YOLOv7's scaling of the loss gains by the number of levels, classes and image size:
    box x 3/L, cls x nc/80 x 3/L, obj x (imgsz/640)^2 x 3/L."""
    autoanchor: bool = True
    # online augmentation (yolopc.data.transforms.AugmentConfig: its defaults, its meanings)
    mosaic: float = AugmentConfig.mosaic
    degrees: float = AugmentConfig.degrees
    translate: float = AugmentConfig.translate
    scale: float = AugmentConfig.scale
    shear: float = AugmentConfig.shear
    fliplr: float = AugmentConfig.fliplr
    flipud: float = AugmentConfig.flipud
    hsv_h: float = AugmentConfig.hsv_h
    hsv_s: float = AugmentConfig.hsv_s
    hsv_v: float = AugmentConfig.hsv_v
    close_mosaic: int = 10
    cache: bool = False
    # evaluation
    val: bool = True
    val_conf: float = 0.001
    val_iou: float = 0.65
    max_det: int = 300
    recipe: str = "yolopc"
    """The recipe the settings started from (see ``RECIPES``): ``yolopc``, the defaults, or
    ``yolov7``, YOLOv7-pose's own."""

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise ValueError(problem)

    def problem(self) -> str | None:
        """What makes these settings untrainable (a size of 0, no epoch...), or None."""
        whole = {"epochs": 1, "batch": 1, "workers": -1, "patience": 0, "nbs": 1,
                 "close_mosaic": 0, "precise_bn": 0, "max_det": 1}
        for key, low in whole.items():
            if getattr(self, key) < low:
                return f"{key} {getattr(self, key)}: must be at least {low}"
        imgsz_problem = schema.imgsz_problem(self.imgsz)
        if imgsz_problem:
            return imgsz_problem
        if not self.lr0 > 0 or not self.lrf > 0:
            return f"lr0 {self.lr0} and lrf {self.lrf} must be positive"
        for key in ("time_limit", "warmup_epochs", "degrees", "translate", "shear",
                    "box_weight", "obj_weight", "cls_weight", "kpt_weight", "kpt_vis_weight",
                    "kpt_l1_weight", "kpt_sigma_final", "weight_decay", "clip_grad"):
            if not getattr(self, key) >= 0:  # also refuses nan
                return f"{key} {getattr(self, key)}: must be 0 or more"
        for key in ("mosaic", "fliplr", "flipud", "hsv_h", "hsv_s", "hsv_v", "val_conf",
                    "momentum"):
            if not 0 <= getattr(self, key) <= 1:
                return f"{key} {getattr(self, key)}: must be within 0 and 1"
        if not 0 <= self.scale < 1:
            return f"scale {self.scale}: must be within 0 and 1 (1 would shrink images to nothing)"
        if not 0 < self.val_iou <= 1:
            return f"val_iou {self.val_iou}: must be within 0 (excluded) and 1"
        return None

    @property
    def loss(self) -> LossConfig:
        """The loss settings, for :class:`~yolopc.losses.criterion.PoseCriterion`."""
        return LossConfig(**{name: getattr(self, name) for name in LOSS_FIELDS})

    @property
    def augment(self) -> AugmentConfig:
        """The online augmentation settings, for the training loader."""
        return AugmentConfig(**{f.name: getattr(self, f.name)
                                for f in dataclasses.fields(AugmentConfig)})

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["kpt_loss_sigmas"] = list(self.kpt_loss_sigmas)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        data = {k: v for k, v in data.items() if k != "extra"}  # read by nothing, older runs
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training settings: {unknown}")
        values = dict(data)
        if "kpt_loss_sigmas" in values:
            values["kpt_loss_sigmas"] = _sigmas(values["kpt_loss_sigmas"])
        return cls(**values)

    def with_overrides(self, overrides: list[str] | dict[str, Any]) -> TrainConfig:
        """A copy with ``key=value`` strings (or a dict) applied, values parsed as YAML.

        A ``recipe`` among them sets every setting of that recipe first (see ``RECIPES``), so
        ``recipe=yolov7 lr0=0.02`` is YOLOv7's recipe with another learning rate.
        """
        pairs = parse_overrides(overrides) if isinstance(overrides, list) else dict(overrides)
        current = self.to_dict()
        if "recipe" in pairs:
            name = pairs.pop("recipe")
            current.update(recipe_settings(name), recipe=name)
        for key, value in pairs.items():
            if key not in current:
                raise ValueError(f"unknown training setting {key!r}")
            current[key] = _coerce(key, value, current[key])
        return TrainConfig.from_dict(current)

    def save(self, path: Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        """Settings from a YAML mapping (a ``recipe`` in it applies first, as in
        :meth:`with_overrides`); ``config.yaml`` of a run reads back as it was."""
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of training settings")
        if "recipe" in data:
            try:
                data = {**recipe_settings(data["recipe"]), **data}
            except ValueError as error:
                raise ValueError(f"{path}: {error}") from None
        return cls.from_dict(data)


YOLOV7_RECIPE: dict[str, Any] = {
    "optimizer": "SGD", "lr0": 0.01, "lrf": 0.01, "momentum": 0.937, "schedule": "cosine",
    "warmup_bias_lr": 0.1, "nbs": 64, "close_mosaic": 0, "obj_target": YOLOV7_LOSS.obj_target,
    "kpt_l1_weight": YOLOV7_LOSS.kpt_l1_weight, "ema_tau": 2000.0, "anchor_bpr": 0.98,
    "box_weight": YOLOV7_LOSS.box_weight, "scale": 0.5,
}
"""YOLOv7-pose's recipe (its ``hyp.pose.yaml`` and ``train.py``) for what the yolopc defaults
change; the other loss gains, augmentation and schedule length are the same in both."""

RECIPES: dict[str, dict[str, Any]] = {
    "yolopc": {key: getattr(TrainConfig(), key) for key in YOLOV7_RECIPE},
    "yolov7": YOLOV7_RECIPE,
}
"""Named sets of training settings: ``recipe=yolov7`` trains as YOLOv7-pose does."""


def recipe_settings(name: str) -> dict[str, Any]:
    """The settings of recipe ``name`` (a key of ``RECIPES``); a clear error for any other."""
    if name not in RECIPES:
        raise ValueError(f"recipe {name!r}: choose one of {sorted(RECIPES)}")
    return RECIPES[name]


def _sigmas(value: Any) -> tuple[float, ...]:
    values = (value,) if isinstance(value, (int, float)) else tuple(value)
    values = tuple(float(v) for v in values)
    if len(values) == 1:
        values = values * schema.NUM_KEYPOINTS
    if len(values) != schema.NUM_KEYPOINTS or any(v <= 0 for v in values):
        raise ValueError(f"kpt_loss_sigmas must be 1 or 6 positive numbers, got {value}")
    return values


def _coerce(key: str, value: Any, current: Any) -> Any:
    """Parse an override to the type of the current value where that is unambiguous."""
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"{key} expects true or false, got {value!r}")
    if isinstance(current, float) and isinstance(value, int):
        return float(value)
    if isinstance(current, int) and not isinstance(value, int):
        raise ValueError(f"{key} expects a whole number, got {value!r}")
    return value


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["lr0=0.005", "mosaic=0"]`` -> ``{"lr0": 0.005, "mosaic": 0}`` (values read as YAML)."""
    pairs = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r}: expected key=value")
        pairs[key.strip()] = yaml.safe_load(value) if value.strip() else None
    return pairs


def numbered_folder(project: str | Path, name: str, exist_ok: bool = False) -> Path:
    """``project/name``, or ``project/name2``, ``name3``... when it exists (unless exist_ok):
    the run folders of ``train``, ``val`` and ``predict``."""
    base = Path(project) / name
    if exist_ok or not base.exists():
        return base
    n = 2
    while (base.parent / f"{base.name}{n}").exists():
        n += 1
    return base.parent / f"{base.name}{n}"
