"""Static int8 quantisation of an exported yolopc ONNX model with ONNX Runtime's tools.

    >>> quantize_onnx("best.onnx", "data/dataset.yaml")   # writes best.int8.onnx
    PosixPath('best.int8.onnx')

Calibration images come from a split of a converted dataset, letterboxed exactly as the
predictor does it (``TeaShootDataset`` without augmentation). The network's convolutions,
activations, concatenations and pooling become int8 (QDQ format: per-channel int8 weights,
uint8 activations, ranges from the calibration images, by default by entropy: the range that
loses the least of each tensor's histogram, clipping rare outliers).

The weights use 7 of their 8 bits by default (``reduce_range``): on x86 CPUs without VNNI
ONNX Runtime multiplies uint8 activations by int8 weights with ``vpmaddubsw``, which adds two
products into a saturating int16 that full-range weights overflow. CPUs with VNNI (and ARM) do
not saturate; ``reduce_range=False`` (``--int8-full-range``) gives them the eighth bit.

These parts stay float32, where 8 bits of one range per tensor cannot hold what they compute:

- the decoding at the end (grid offsets, anchors, pixels), so boxes and keypoints keep their
  pixel precision;
- the head (its keypoint towers and output convolutions, whose one output mixes box,
  objectness, class and keypoint logits of very different ranges), and the stride-4 detail
  its finest keypoint towers read when the network has one (``kpt_detail``), and the
  keypoint refiner (``kpt_refine``), whose shifts are fractions of a pixel;
- the DSConv sampling arithmetic (snake coordinates, gathers and interpolation): only the
  snake's convolutions are quantised;
- by default the neck (``float_modules``; ``()`` quantises it too): its activations have the
  widest and least predictable ranges.

``float_modules`` names network modules (``neck``, ``backbone.stem``, ``backbone.stages.0``).
What each choice costs in accuracy and gains in speed is measured in docs/int8.md.

The output layout and metadata are those of the float model, with ``precision`` and
``quantization`` added.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod

from yolopc.progress import progress_bar

CALIBRATION_IMAGES = 64
"""Default number of calibration images."""
FLOAT_MODULES = ("neck",)
"""Network modules the int8 model keeps float by default, besides the head."""
NETWORK_PREFIX = "/model/"
"""Node names of the network inside :class:`~yolopc.export.onnx.DecodedOutput`; the others
(the decoding) are left in float32."""
CALIBRATION_METHODS = {"percentile": CalibrationMethod.Percentile,
                       "minmax": CalibrationMethod.MinMax,
                       "entropy": CalibrationMethod.Entropy}
"""``method`` names of :func:`quantize_onnx` -> ONNX Runtime's calibration methods."""


def float_modules_from_words(words: list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """``--int8-float`` words -> ``float_modules``: absent, :data:`FLOAT_MODULES`; ``none``, no
    module; else the modules named."""
    if words is None:
        return FLOAT_MODULES
    return () if list(words) == ["none"] else tuple(words)


def module_prefix(module: str) -> str:
    """ONNX node-name prefix of a network module: ``neck`` -> ``/model/neck/``,
    ``backbone.stages.0`` -> ``/model/backbone/stages.0/`` (an index stays with its list)."""
    parts: list[str] = []
    for word in module.strip(".").split("."):
        if word.isdigit() and parts:
            parts[-1] += f".{word}"
        else:
            parts.append(word)
    return NETWORK_PREFIX + "".join(f"{part}/" for part in parts)


def quantized_nodes(nodes: list[Any], float_modules: tuple[str, ...] = ()) -> list[str]:
    """Names of the ONNX nodes to quantise (see the module docstring for those left float).

    nodes: the graph's ``NodeProto`` list; names are the exporter's module paths, e.g.
    ``/model/backbone/stages.2/stages.2.1/chain.0/snake_x/Gather`` (sampling, float),
    ``/model/backbone/stages.2/stages.2.1/chain.0/snake_x/Conv_1`` (its weighing, int8) and
    ``/model/head/kpt.0/kpt.0.1/conv/Conv`` (the head, float).
    float_modules: network modules also left float (``neck``, ``backbone.stem``, ...).

    Raises:
        ValueError: when a module of ``float_modules`` names no node of the graph.
    """
    skipped = {module: module_prefix(module) for module in float_modules}
    for module, prefix in skipped.items():
        if not any(node.name.startswith(prefix) for node in nodes):
            raise ValueError(f"no module {module!r} in the network (no ONNX node under "
                             f"{prefix}); name one like neck, backbone.stem, backbone.stages.0")
    chosen = []
    for node in nodes:
        name = node.name
        if not name.startswith(NETWORK_PREFIX):
            continue  # the decoding
        if "/snake_" in name:
            inside = name.split("/snake_", 1)[1].split("/", 1)[-1]  # path below snake_x/
            if node.op_type != "Conv" and "/" not in inside:
                continue  # the snake's own sampling arithmetic
        if name.startswith(tuple(NETWORK_PREFIX + f"{m}/" for m in ("head", "detail",
                                                                      "refiner"))):
            continue  # the head, the detail its towers read and the keypoint refiner
        if any(name.startswith(prefix) for prefix in skipped.values()):
            continue  # asked for
        chosen.append(name)
    return chosen


def int8_path(float_path: str | Path) -> Path:
    """``best.onnx`` -> ``best.int8.onnx`` (beside it)."""
    float_path = Path(float_path)
    return float_path.with_name(f"{float_path.stem}.int8.onnx")


def calibration_indices(count: int, available: int) -> list[int]:
    """``count`` image indices spread evenly over ``available`` images (all if fewer)."""
    if count < 1:
        raise ValueError(f"calibration needs at least one image, got {count}")
    if available <= count:
        return list(range(available))
    return [int(i) for i in np.linspace(0, available - 1, count).round()]


CHUNK_BATCHES = 8
"""Calibration batches per chunk: ONNX Runtime's histogram calibrators keep every activation
of the images they are given (about 130 MB an image for ``yolo-pc-n`` at 320 px, four times
that at 640), so the images go through in chunks whose histograms are merged."""


class _Calibration(CalibrationDataReader):
    """ONNX Runtime's ``CalibrationDataReader``: batches of letterboxed images of one split,
    read in ranges of batches (``set_range``) so that calibration can go chunk by chunk."""

    def __init__(self, dataset: Any, indices: list[int], batch: int, input_name: str,
                 progress: bool = True) -> None:
        self.dataset, self.indices, self.batch = dataset, indices, batch
        self.input_name = input_name
        self.set_range(0, len(self))
        self.bar = progress_bar(total=len(indices), enabled=progress, desc="calibrating",
                                unit="image")

    def close(self) -> None:
        self.bar.close()

    def __len__(self) -> int:
        """The number of batches."""
        return -(-len(self.indices) // self.batch)

    def set_range(self, start_index: int, end_index: int) -> None:
        """Read batches ``start_index`` to ``end_index`` (exclusive) next."""
        self.position, self.end = start_index, min(end_index, len(self))

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.position >= self.end:
            return None
        start = self.position * self.batch
        chosen = self.indices[start : start + self.batch]
        self.position += 1
        images = [self.dataset[i]["image"].numpy() for i in chosen]
        self.bar.update(len(images))
        while len(images) < self.batch:  # a static batch larger than the last chunk
            images.append(np.zeros_like(images[0]))
        return {self.input_name: np.stack(images).astype(np.float32)}


def chunk_size(batches: int, most: int = CHUNK_BATCHES) -> int:
    """The largest divisor of ``batches`` up to ``most`` (ONNX Runtime's chunked calibration
    needs chunks of equal size)."""
    return max(d for d in range(1, min(batches, most) + 1) if batches % d == 0)


def quantize_onnx(
    float_path: str | Path,
    data: str | Path,
    out: str | Path | None = None,
    images: int = CALIBRATION_IMAGES,
    split: str = "train",
    method: str = "entropy",
    reduce_range: bool = True,
    float_modules: tuple[str, ...] | list[str] = FLOAT_MODULES,
    progress: bool = True,
) -> Path:
    """Write an int8 copy of the yolopc ONNX file ``float_path``, calibrated on ``data``.

    Args:
        float_path: a float model written by :func:`yolopc.export.onnx.export_onnx`.
        data: the dataset (``dataset.yaml`` or its folder) whose ``split`` gives calibration
            images, at the model's input size.
        out: the file to write; default :func:`int8_path` of ``float_path``.
        images: how many calibration images, spread evenly over the split.
        split: the split to calibrate on (``train`` by default: never the test split you
            then judge the model on).
        method: how activation ranges are read from the calibration images: ``entropy`` (the
            default), ``percentile`` (their 99.99th) or ``minmax``.
        reduce_range: 7-bit weights (the default), which x86 CPUs without VNNI need to
            multiply without saturating (module docstring); False for 8-bit weights on CPUs
            with VNNI or ARM.
        float_modules: network modules left float besides the head (module docstring;
            default the neck, ``()`` for none).
        progress: a progress bar over the calibration images (on a terminal).

    Returns:
        ``out`` as a Path, written atomically.

    Raises:
        ValueError: naming the file, when it is not a yolopc export; or the dataset and split,
            when they hold no images.
    """
    import onnx

    from yolopc.data.dataset import TeaShootDataset
    from yolopc.inference.onnx_runtime import OnnxPoseModel

    if method not in CALIBRATION_METHODS:
        raise ValueError(f"unknown calibration method {method!r}; choose one of "
                         f"{', '.join(CALIBRATION_METHODS)}")
    float_path = Path(float_path)
    model = OnnxPoseModel(float_path)  # checks the file and its metadata
    if model.metadata.get("precision", "fp32") != "fp32":
        raise ValueError(f"{float_path}: already quantised ({model.metadata['precision']}); "
                         "quantise the float export")
    out = Path(out) if out is not None else int8_path(float_path)
    dataset = TeaShootDataset(data, split, model.imgsz)
    indices = calibration_indices(images, len(dataset))
    reader = _Calibration(dataset, indices, model.batch or 1, model.input_name, progress)

    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".quantize-") as tmp:
        quantized = Path(tmp) / "quantized.onnx"
        _quantize(float_path, Path(tmp), quantized, reader, method, reduce_range,
                  tuple(float_modules))
        proto = onnx.load(str(quantized))
        _set_metadata(proto, {
            "precision": "int8",
            "quantization": json.dumps({
                "tool": "onnxruntime.quantization.quantize_static", "format": "QDQ",
                "weights": "int8 per channel" + (", 7-bit range" if reduce_range else ""),
                "reduce_range": reduce_range, "activations": "uint8",
                "float_modules": list(float_modules),
                "calibration": method, "calibration_images": len(indices),
                "calibration_split": split, "calibration_data": str(data),
                "float_model": float_path.name}),
        })
        onnx.save(proto, str(quantized))
        os.replace(quantized, out)
    return out


class _QuantiserNotes(logging.Filter):
    """Drops the quantiser's notes below ERROR (one warning per weight without a channel axis)."""

    def filter(self, record: logging.LogRecord) -> bool:
        inside = "/onnxruntime/quantization/" in record.pathname.replace("\\", "/")
        return record.levelno >= logging.ERROR or not inside


@contextlib.contextmanager
def quiet_quantiser() -> Iterator[None]:
    """ONNX Runtime's calibration prints a line per chunk ("Collecting tensor data...") and
    its quantiser logs warnings through the root logger; within this block neither reaches
    the terminal (errors still do). The root logger is left as it was: no handler is added
    to it for good (as ``logging.warning``'s ``basicConfig`` would)."""
    root, notes, placeholder = logging.getLogger(), _QuantiserNotes(), logging.NullHandler()
    root.addFilter(notes)
    root.addHandler(placeholder)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        root.removeHandler(placeholder)
        root.removeFilter(notes)


def _quantize(float_path: Path, tmp: Path, quantized: Path, reader: _Calibration, method: str,
              reduce_range: bool, float_modules: tuple[str, ...]) -> None:
    """ONNX Runtime's pre-processing and static QDQ quantisation of the network nodes of
    ``float_path`` (not the decoding, the head or ``float_modules``) into ``quantized``."""
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    prepared = tmp / "prepared.onnx"
    quant_pre_process(str(float_path), str(prepared), skip_symbolic_shape=True)
    graph = onnx.load(str(prepared), load_external_data=False).graph
    try:
        network = quantized_nodes(list(graph.node), float_modules)
    except ValueError as error:
        raise ValueError(f"{float_path}: {error}") from None
    if not network:
        raise ValueError(f"{float_path}: no network nodes named {NETWORK_PREFIX}...; export "
                         "it with `yolopc export`")
    with quiet_quantiser():
        quantize_static(
            str(prepared), str(quantized), reader, quant_format=QuantFormat.QDQ,
            per_channel=True, reduce_range=reduce_range,
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=CALIBRATION_METHODS[method],
            nodes_to_quantize=network,
            extra_options={"CalibStridedMinMax": chunk_size(len(reader)),
                           **({"CalibPercentile": 99.99} if method == "percentile" else {})},
        )
    reader.close()


def _set_metadata(proto: Any, values: dict[str, str]) -> None:
    """Set (or replace) ``metadata_props`` entries; drop the quantiser's working notes."""
    keep = [(p.key, p.value) for p in proto.metadata_props
            if p.key not in values and not p.key.startswith("onnx.")]
    del proto.metadata_props[:]
    for key, value in [*keep, *values.items()]:
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
