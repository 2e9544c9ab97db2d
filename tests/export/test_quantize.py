"""Static int8 quantisation of an exported model with ONNX Runtime's tools."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from yolopc import YOLOPC  # noqa: E402
from yolopc.export.quantize import (  # noqa: E402
    _Calibration,
    calibration_indices,
    chunk_size,
    float_modules_from_words,
    int8_path,
    module_prefix,
    quantize_onnx,
    quantized_nodes,
)
from yolopc.inference.onnx_runtime import OnnxPoseModel  # noqa: E402

IMGSZ = 64


@pytest.fixture(scope="module")
def exported(tmp_path_factory, synthetic_dataset):
    """A float yolo-pc-n export at 64 px, its int8 copy, and the calibration dataset."""
    root = tmp_path_factory.mktemp("quantize")
    model = YOLOPC.from_preset("yolo-pc-n")
    float_path = model.export(path=root / "m.onnx", imgsz=IMGSZ)
    int8_file = quantize_onnx(float_path, synthetic_dataset, images=3)  # entropy, 7-bit
    return float_path, int8_file, synthetic_dataset


def test_int8_model_sits_beside_the_float_one_with_its_metadata(exported):
    float_path, int8_file, _ = exported
    assert int8_file == int8_path(float_path) == float_path.with_name("m.int8.onnx")
    assert int8_file.stat().st_size < 0.75 * float_path.stat().st_size  # backbone in int8
    float_model, int8_model = OnnxPoseModel(float_path), OnnxPoseModel(int8_file)
    assert float_model.metadata["precision"] == "fp32"
    assert int8_model.metadata["precision"] == "int8"
    notes = json.loads(int8_model.metadata["quantization"])
    assert notes["calibration_images"] == 3 and notes["calibration_split"] == "train"
    assert notes["calibration"] == "entropy" and notes["float_modules"] == ["neck"]
    for key in ("class_names", "keypoint_names", "anchors", "strides", "imgsz", "model_config"):
        assert int8_model.metadata[key] == float_model.metadata[key]
    images = np.random.default_rng(0).random((2, 3, IMGSZ, IMGSZ), np.float32)
    assert int8_model(images).shape == float_model(images).shape


def test_decoding_head_outputs_and_snake_sampling_stay_float(exported):
    float_path, int8_file, _ = exported
    graph = onnx.load(str(float_path)).graph
    chosen = set(quantized_nodes(list(graph.node)))
    names = {node.name: node.op_type for node in graph.node}
    assert chosen and all(name.startswith("/model/") for name in chosen)
    snake = [n for n in names if "/snake_x/" in n]
    assert any(names[n] == "Conv" and n in chosen for n in snake)  # the snake's convolutions
    assert not any(names[n] == "Gather" and n in chosen for n in snake)  # its sampling
    assert not any(n.startswith("/model/head/det.") and n in chosen for n in names)
    assert not any(n.startswith("/model/head/") for n in chosen)  # the head stays float
    assert any(n.startswith("/model/detail/") for n in names)  # the nano's keypoint detail...
    assert not any(n.startswith("/model/detail/") for n in chosen)  # ...stays float with it
    assert any(n.startswith("/model/neck/") and names[n] == "Conv" for n in chosen)
    # in the int8 graph, every dequantised tensor is read inside the network: the decoding
    # (and the head's output convolutions) read floats computed in float
    quantized = onnx.load(str(int8_file)).graph
    dequantized = {out for node in quantized.node if node.op_type == "DequantizeLinear"
                   for out in node.output}
    readers = [node for node in quantized.node if dequantized & set(node.input)]
    # (the detail's ReOrg, which the optimiser fuses into one SpaceToDepth, loses its scope)
    assert readers and all(node.name.startswith("/model/") or node.op_type == "SpaceToDepth"
                           for node in readers)
    float_weights = {init.name for init in quantized.initializer if init.data_type == 1}
    output_convs = [node for node in quantized.node
                    if node.op_type == "Conv" and node.name.startswith("/model/head/det.")]
    assert output_convs and all(node.input[1] in float_weights for node in output_convs)


def _int8_weights(path):
    """Every int8 weight of a quantised model, flattened."""
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    return np.concatenate([numpy_helper.to_array(init).ravel() for init in graph.initializer
                           if init.data_type == onnx.TensorProto.INT8])


def test_weights_keep_to_7_bits_unless_full_range_is_asked(exported):
    # x86 CPUs without VNNI add two uint8 x int8 products in a saturating int16: 7-bit weights
    # cannot overflow it; full-range weights can, and cost R17 3 to 11 points of box AP50
    float_path, int8_file, root = exported
    reduced = _int8_weights(int8_file)
    assert reduced.min() >= -64 and reduced.max() <= 64 and np.abs(reduced).max() >= 60
    assert json.loads(OnnxPoseModel(int8_file).metadata["quantization"])["reduce_range"] is True
    full_file = quantize_onnx(float_path, root, out=float_path.with_name("full.int8.onnx"),
                              images=3, method="minmax", reduce_range=False)
    full = _int8_weights(full_file)
    assert np.abs(full).max() >= 120  # each channel's largest weight takes the whole range
    assert json.loads(OnnxPoseModel(full_file).metadata["quantization"])["reduce_range"] is False


def test_modules_named_float_stay_float(exported):
    float_path, _, root = exported
    assert module_prefix("neck") == "/model/neck/"
    assert module_prefix("backbone.stages.0") == "/model/backbone/stages.0/"
    nodes = list(onnx.load(str(float_path)).graph.node)
    default = set(quantized_nodes(nodes))
    kept = set(quantized_nodes(nodes, ("neck", "backbone.stem")))
    assert kept < default
    assert {n for n in default - kept} == {n for n in default
                                           if n.startswith(("/model/neck/",
                                                            "/model/backbone/stem/"))}
    assert any(n.startswith("/model/backbone/stages.0/") for n in kept)
    with pytest.raises(ValueError, match="no module 'nek'"):
        quantized_nodes(nodes, ("nek",))

    # by default the neck stays float; named modules replace that choice
    for int8_file, floats in ((exported[1], ("/model/neck/",)),
                              (quantize_onnx(float_path, root, out=float_path.with_name("s.onnx"),
                                             images=3, method="minmax",
                                             float_modules=["backbone.stem"]),
                               ("/model/backbone/stem/",))):
        graph = onnx.load(str(int8_file)).graph
        float_weights = {init.name for init in graph.initializer if init.data_type == 1}
        convs = {node.name: node.input[1] for node in graph.node if node.op_type == "Conv"
                 and node.name.startswith(("/model/backbone/", "/model/neck/"))}
        kept = {name for name in convs if convs[name] in float_weights}
        assert kept and kept == {name for name in convs if name.startswith(floats)}
    notes = json.loads(OnnxPoseModel(int8_file).metadata["quantization"])
    assert notes["float_modules"] == ["backbone.stem"]
    with pytest.raises(ValueError, match=r"m\.onnx: no module 'nek'"):
        quantize_onnx(float_path, root, out=float_path.with_name("x.onnx"), images=1,
                      float_modules=["nek"])


def test_int8_float_words_name_the_modules_none_or_the_default():
    assert float_modules_from_words(None) == ("neck",)
    assert float_modules_from_words(["none"]) == ()
    assert float_modules_from_words(["neck", "backbone.stem"]) == ("neck", "backbone.stem")


def test_quantising_twice_or_with_a_bad_method_is_refused(exported):
    float_path, int8_file, root = exported
    with pytest.raises(ValueError, match="already quantised"):
        quantize_onnx(int8_file, root, out=int8_file.with_name("again.onnx"))
    with pytest.raises(ValueError, match="calibration method"):
        quantize_onnx(float_path, root, method="guess")


def test_calibration_images_are_spread_over_the_split():
    assert calibration_indices(3, 10) == [0, 4, 9]  # 0, 4.5 rounded to even, 9
    assert calibration_indices(8, 5) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="at least one"):
        calibration_indices(0, 5)


def test_calibration_goes_in_equal_chunks_of_batches():
    assert [chunk_size(n) for n in (64, 7, 11, 12, 1)] == [8, 7, 1, 6, 1]

    class Images:
        def __getitem__(self, i):
            return {"image": torch.full((3, 2, 2), float(i))}

    reader = _Calibration(Images(), [10, 11, 12, 13, 14], batch=2, input_name="images")
    assert len(reader) == 3  # the last batch is padded with a zero image
    reader.set_range(1, 3)
    seen = []
    while (batch := reader.get_next()) is not None:
        seen.append(batch["images"][:, 0, 0, 0].tolist())
    assert seen == [[12.0, 13.0], [14.0, 0.0]]


def test_calibration_leaves_the_terminal_and_the_root_logger_alone(exported, capfd, caplog):
    """ONNX Runtime prints a line per calibration chunk and warns once per weight without a
    channel axis; a table printed around an int8 export must not drown in them."""
    import logging

    float_path, _, root = exported
    handlers = list(logging.getLogger().handlers)
    with caplog.at_level(logging.WARNING):
        quantize_onnx(float_path, root, out=float_path.with_name("quiet.int8.onnx"), images=3,
                      progress=False)
    out, err = capfd.readouterr()
    assert "Collecting tensor data" not in out + err and "out-of-range" not in out + err
    assert not [r for r in caplog.records if "onnxruntime" in r.pathname]
    assert logging.getLogger().handlers == handlers
