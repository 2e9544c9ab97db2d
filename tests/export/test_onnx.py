"""ONNX export of the whole model (decoding in the graph) and the torch-free runtime.

Parity tolerance ("fused torch and ONNX Runtime agree to 1e-3"): scores (objectness, class
scores, keypoint confidences) within 1e-3 absolute; pixel coordinates (boxes, keypoints) within
1e-3 of the image side plus 1e-3 of their own magnitude (boxes of an untrained model reach
several times the image size).
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from yolopc import __version__, schema  # noqa: E402
from yolopc.export.onnx import DecodedOutput, export_onnx, onnx_metadata  # noqa: E402
from yolopc.inference.onnx_runtime import OnnxPoseModel  # noqa: E402
from yolopc.models.dsconv import DSConv  # noqa: E402
from yolopc.models.ela import ELA  # noqa: E402
from yolopc.models.yolo_pose import YOLOPose, preset  # noqa: E402

IMGSZ = 128
NC, K = schema.NUM_CLASSES, schema.NUM_KEYPOINTS
NO = 5 + NC + 3 * K
SCORES = np.r_[4 : 5 + NC, 5 + NC + 2 : NO : 3]  # objectness, classes, keypoint confidences
COORDS = np.setdiff1d(np.arange(NO), SCORES)  # box xyxy, keypoint x and y (pixels)


def n_predictions(h: int, w: int) -> int:
    return 3 * sum((h // s) * (w // s) for s in (8, 16, 32))  # the nano's three levels


def assert_parity(actual: np.ndarray, expected: np.ndarray, side: int) -> None:
    """(B, N, NO) predictions agree: scores to 1e-3, coordinates to 1e-3 of the image side."""
    assert actual.shape == expected.shape and actual.dtype == np.float32
    np.testing.assert_allclose(actual[..., SCORES], expected[..., SCORES], rtol=0, atol=1e-3)
    np.testing.assert_allclose(actual[..., COORDS] / side, expected[..., COORDS] / side,
                               rtol=1e-3, atol=1e-3)


def images(shape: tuple[int, ...], seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random(shape, dtype=np.float32)


@pytest.fixture(scope="module")
def model() -> YOLOPose:
    """yolo-pc-n with random weights and non-trivial BatchNorm statistics, in eval mode."""
    torch.manual_seed(0)
    net = YOLOPose(preset("yolo-pc-n"))
    norms = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    for bn in norms:
        nn.init.uniform_(bn.weight, 0.5, 1.0)
        nn.init.normal_(bn.bias, 0.0, 0.1)
        bn.momentum = None  # cumulative average of the batches below
    net.train()
    with torch.no_grad():  # at 256 px: BatchNorm statistics from tiny maps are ill-conditioned
        for _ in range(2):
            net(torch.rand(4, 3, 256, 256))
    for bn in norms:
        bn.momentum = 0.03
    return net.eval()


@pytest.fixture(scope="module")
def reference(model: YOLOPose) -> DecodedOutput:
    return DecodedOutput(copy.deepcopy(model).fuse()).eval()


def torch_predictions(reference: DecodedOutput, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return reference(torch.from_numpy(x)).numpy()


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("onnx")


@pytest.fixture(scope="module")
def static_path(model: YOLOPose, folder: Path) -> Path:
    return export_onnx(model, folder / "static.onnx", imgsz=IMGSZ)


@pytest.fixture(scope="module")
def dynamic_path(model: YOLOPose, folder: Path) -> Path:
    return export_onnx(model, folder / "dynamic.onnx", imgsz=IMGSZ, dynamic=True)


def test_preset_uses_dsconv_and_ela(model: YOLOPose) -> None:
    assert model.config.dsconv and model.config.ela and model.config.ghost
    kinds = {type(m) for m in model.modules()}
    assert DSConv in kinds and ELA in kinds


def test_static_parity_and_graph(model: YOLOPose, reference: DecodedOutput,
                                 static_path: Path) -> None:
    runner = OnnxPoseModel(static_path, threads=1)
    x = images((1, 3, IMGSZ, IMGSZ), seed=1)
    expected = torch_predictions(reference, x)
    assert expected.shape == (1, n_predictions(IMGSZ, IMGSZ), NO)
    assert_parity(runner(x), expected, IMGSZ)

    graph = onnx.load(str(static_path)).graph
    ops = {node.op_type for node in graph.node}
    assert not ops & {"BatchNormalization", "Dropout", "Loop"}  # fused, eval, no embedding_bag
    assert {"Gather", "CumSum", "Tanh"} <= ops  # DSConv's ONNX sampling path
    assert [i.name for i in graph.input] == ["images"]
    assert [o.name for o in graph.output] == ["predictions"]
    dims = [d.dim_value for d in graph.input[0].type.tensor_type.shape.dim]
    assert dims == [1, 3, IMGSZ, IMGSZ]
    # the exporter worked on a fused copy: the model itself is untouched
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())


def test_static_model_runs_larger_batches_in_chunks(reference: DecodedOutput,
                                                     static_path: Path) -> None:
    x = images((3, 3, IMGSZ, IMGSZ), seed=2)
    assert_parity(OnnxPoseModel(static_path)(x), torch_predictions(reference, x), IMGSZ)


def test_static_batch_two_pads_the_last_chunk(model: YOLOPose, reference: DecodedOutput,
                                               tmp_path: Path) -> None:
    runner = OnnxPoseModel(export_onnx(model, tmp_path / "b2.onnx", imgsz=IMGSZ, batch=2))
    assert (runner.batch, runner.metadata["batch"]) == (2, 2)
    x = images((3, 3, IMGSZ, IMGSZ), seed=4)
    assert_parity(runner(x), torch_predictions(reference, x), IMGSZ)


def test_metadata_round_trip(model: YOLOPose, static_path: Path, dynamic_path: Path) -> None:
    runner = OnnxPoseModel(static_path)
    meta = runner.metadata
    assert meta["yolopc_version"] == __version__
    assert meta["class_names"] == list(schema.CLASS_NAMES)
    assert meta["keypoint_names"] == list(schema.KEYPOINT_NAMES)
    assert meta["class_keypoints"] == {k: list(v) for k, v in schema.CLASS_KEYPOINTS.items()}
    np.testing.assert_allclose(np.array(meta["anchors"]), model.anchors.numpy())
    assert meta["strides"] == [8, 16, 32]
    assert meta["preset"] == "yolo-pc-n" and meta["model_config"] == model.config.to_dict()
    assert (runner.imgsz, runner.dynamic) == (meta["imgsz"], meta["dynamic"]) == (IMGSZ, False)
    assert "objectness" in meta["output_layout"]
    assert OnnxPoseModel(dynamic_path).dynamic is True
    strings = onnx_metadata(model, 640, True)
    assert all(isinstance(v, str) for v in strings.values())
    assert json.loads(strings["dynamic"]) is True and strings["imgsz"] == "640"


def test_dynamic_batch_and_size(reference: DecodedOutput, dynamic_path: Path) -> None:
    runner = OnnxPoseModel(dynamic_path)
    for shape in [(2, 3, 192, 192), (1, 3, 128, 192)]:
        x = images(shape, seed=3)
        out = runner(x)
        assert out.shape == (shape[0], n_predictions(*shape[2:]), NO)
        assert_parity(out, torch_predictions(reference, x), max(shape[2:]))


def test_wrong_image_shapes_are_refused(static_path: Path, dynamic_path: Path) -> None:
    static, dynamic = OnnxPoseModel(static_path), OnnxPoseModel(dynamic_path)
    with pytest.raises(ValueError, match="exported for 128 x 128"):
        static(images((1, 3, 192, 192), seed=0))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        static(images((1, 1, 128, 128), seed=0))
    with pytest.raises(ValueError, match="multiples of 64"):
        dynamic(images((1, 3, 128, 100), seed=0))


@pytest.mark.parametrize("imgsz", [100, 0, 96])
def test_imgsz_must_be_a_multiple_of_64(model: YOLOPose, tmp_path: Path, imgsz: int) -> None:
    with pytest.raises(ValueError, match="multiple of 64"):
        export_onnx(model, tmp_path / "m.onnx", imgsz=imgsz)
    assert not list(tmp_path.iterdir())


def test_export_leaves_no_temporary_files(folder: Path, static_path: Path,
                                          dynamic_path: Path) -> None:
    assert sorted(p.name for p in folder.iterdir()) == ["dynamic.onnx", "static.onnx"]


def test_clear_errors_for_bad_files(tmp_path: Path) -> None:
    missing = tmp_path / "missing.onnx"
    with pytest.raises(ValueError, match="missing.onnx"):
        OnnxPoseModel(missing)
    text = tmp_path / "notes.onnx"
    text.write_text("not a model\n")
    with pytest.raises(ValueError, match="notes.onnx.*not a readable ONNX"):
        OnnxPoseModel(text)
    helper = onnx.helper
    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "plain",
        [helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])])
    foreign = tmp_path / "foreign.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), foreign)
    with pytest.raises(ValueError, match="foreign.onnx.*not a yolopc ONNX"):
        OnnxPoseModel(foreign)


def test_runtime_imports_no_torch(static_path: Path) -> None:
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "from yolopc.inference.onnx_runtime import OnnxPoseModel\n"
        f"m = OnnxPoseModel({str(static_path)!r}, threads=1)\n"
        "out = m(np.zeros((2, 3, m.imgsz, m.imgsz), np.float32))\n"
        "assert 'torch' not in [k for k, v in sys.modules.items() if v is not None]\n"
        "print(out.shape, m.metadata['class_names'])\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [
        str(Path(__file__).resolve().parents[2] / "src"), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"(2, {n_predictions(IMGSZ, IMGSZ)}, {NO}) ['Bud1', 'Bud2']"


@pytest.mark.parametrize("refiner", [{"kpt_refine_patch": 3, "kpt_refine_top": 0},
                                     {"kpt_refine_top": 40}])
def test_keypoint_refiner_exports_with_parity(tmp_path: Path, refiner: dict) -> None:
    """A network with the keypoint refiner (``kpt_refine``: with a 3 x 3 patch; refining the
    40 candidates of highest objectness alone) exports with GridSample and agrees with torch,
    at the trace size and another; opsets without GridSample are refused. Candidates that tie
    with the 40th objectness are left out of the comparison: which of them a top-k takes is
    the runtime's choice (a random network's coarse level has many equal scores)."""
    from dataclasses import replace

    torch.manual_seed(0)
    net = YOLOPose(replace(preset("yolo-pc-n"), kpt_refine=8, **refiner)).eval()
    with torch.no_grad():  # a refiner that shifts: its last layer is zero when new
        net.refiner.mlp.weight2.normal_(0.0, 0.5)
        net.refiner.mlp.bias2.normal_(0.0, 0.5)
    path = export_onnx(net, tmp_path / "refine.onnx", imgsz=IMGSZ, dynamic=True)
    assert "GridSample" in {node.op_type for node in onnx.load(str(path)).graph.node}
    reference = DecodedOutput(copy.deepcopy(net).fuse()).eval()
    runner = OnnxPoseModel(path, threads=1)
    for shape in ((1, 3, IMGSZ, IMGSZ), (2, 3, 192, 128)):
        x = images(shape, seed=3)
        actual, expected = runner(x), torch_predictions(reference, x)
        if net.config.kpt_refine_top:
            objectness = expected[..., 4]
            cut = np.sort(objectness, axis=1)[:, -net.config.kpt_refine_top][:, None]
            clear = np.abs(objectness - cut).min(axis=0) > 1e-5  # no image ties there
            assert clear.sum() > 0.9 * clear.size
            actual, expected = actual[:, clear], expected[:, clear]
        assert_parity(actual, expected, max(shape[2:]))
    with pytest.raises(ValueError, match="GridSample"):
        export_onnx(net, tmp_path / "old.onnx", imgsz=IMGSZ, opset=15)
