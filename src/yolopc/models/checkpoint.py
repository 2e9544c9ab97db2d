"""Checkpoints: plain dicts of tensors and built-in types that ``torch.load(weights_only=True)``
reads, written atomically (a temporary file, then ``os.replace``).

Keys: ``format`` (``"yolopc-checkpoint"``), ``format_version``, ``model_state`` (state dict),
``model_config`` (``ModelConfig.to_dict()``), ``class_names``, ``keypoint_names``,
``class_keypoints``, ``anchors`` ((L, 3, 2) pixels, also in the state dict), ``imgsz``,
``train_args``, ``metrics``, ``epoch``, and whatever else the trainer adds.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import torch

from yolopc import __version__, schema
from yolopc.models.yolo_pose import ModelConfig, YOLOPose
from yolopc.weights import resolve_weights

FORMAT = "yolopc-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the problem."""


def checkpoint_dict(model: YOLOPose, imgsz: int = 640, train_args: dict | None = None,
                    metrics: dict | None = None, **extra: Any) -> dict[str, Any]:
    """The checkpoint of ``model`` as a plain dict."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "yolopc_version": __version__,
        "model_state": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "model_config": model.config.to_dict(),
        "class_names": list(schema.CLASS_NAMES),
        "keypoint_names": list(schema.KEYPOINT_NAMES),
        "class_keypoints": {k: list(v) for k, v in schema.CLASS_KEYPOINTS.items()},
        "anchors": model.anchors.detach().cpu().clone(),
        "imgsz": int(imgsz),
        "train_args": dict(train_args or {}),
        "metrics": dict(metrics or {}),
        **extra,
    }


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> Path:
    """Write ``checkpoint`` to ``path`` atomically: a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(checkpoint, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a yolopc checkpoint with ``weights_only=True`` (a path, or the name of weights
    shipped in ``yolopc.weights``); raise :class:`CheckpointError` for a missing, truncated or
    foreign file."""
    try:
        path = resolve_weights(path)
    except FileNotFoundError as error:
        raise CheckpointError(str(error)) from None
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # a pickle not written by torch.save: refused below
            warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # arbitrary bytes can fail inside the unpickler in many ways
        if "weights only load failed" in str(error).lower():
            raise CheckpointError(f"{path}: holds Python objects besides tensors and plain data; "
                                  "refused, since loading them could run code from the file "
                                  "(a yolopc checkpoint holds none)") from None
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error)
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or not written by "
                              f"torch.save: {first_line})") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a yolopc checkpoint (another program's weights?); "
                              "expected a dict with format='yolopc-checkpoint'")
    if checkpoint.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(f"{path}: written by a newer yolopc "
                              f"({checkpoint.get('yolopc_version')}); upgrade to read it")
    return checkpoint


def _check_schema(checkpoint: dict[str, Any], config: ModelConfig, source: str) -> None:
    """The classes and keypoint slots of a checkpoint must be the ones this code decodes."""
    wanted = (schema.NUM_CLASSES, schema.NUM_KEYPOINTS)
    if (config.num_classes, config.num_keypoints) != wanted:
        raise CheckpointError(
            f"{source}: a model of {config.num_classes} classes and {config.num_keypoints} "
            f"keypoint slots; yolopc reads {wanted[0]} classes ({', '.join(schema.CLASS_NAMES)}) "
            f"and {wanted[1]} keypoint slots")
    for key, names in (("class_names", schema.CLASS_NAMES),
                       ("keypoint_names", schema.KEYPOINT_NAMES)):
        given = checkpoint.get(key)
        if given is not None and list(given) != list(names):
            raise CheckpointError(f"{source}: {key} {list(given)} are not yolopc's "
                                  f"{list(names)}")


def model_from_checkpoint(checkpoint: dict[str, Any], source: str = "checkpoint") -> YOLOPose:
    """Rebuild the exact model of a checkpoint dict (config, weights, anchors)."""
    try:
        config = ModelConfig.from_dict(checkpoint["model_config"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{source}: bad model_config ({error})") from None
    _check_schema(checkpoint, config, source)
    model = YOLOPose(config)
    state = checkpoint.get("model_state")
    if not isinstance(state, dict):
        raise CheckpointError(f"{source}: no model_state")
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in expected.items()
             if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unexpected or wrong:
        details = "; ".join(filter(None, [
            f"missing {missing[:3]}{'...' if len(missing) > 3 else ''}" if missing else "",
            f"unexpected {unexpected[:3]}{'...' if len(unexpected) > 3 else ''}"
            if unexpected else "",
            f"wrong shape {wrong[:3]}" if wrong else ""]))
        raise CheckpointError(f"{source}: weights do not fit the {config.name} model ({details})")
    model.load_state_dict(state)
    return model
