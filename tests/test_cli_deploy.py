"""``yolopc predict`` and ``yolopc export`` from the command line, including the torch-free
ONNX Runtime path a robot computer runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from yolopc import YOLOPC
from yolopc.cli import main
from yolopc.data.labelme import read_labelme
from yolopc.data.synth import synthesize
from yolopc.inference.results import load_json_schema

VALIDATOR = jsonschema.Draft202012Validator(load_json_schema())
# A fresh network is unsure of everything: a very low threshold makes it report shoots.
LOW = ["--conf", "0.0001", "--kpt-conf", "0.4", "--max-det", "5", "--quiet"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("deploy")
    model = YOLOPC.from_preset("yolo-pc-n")
    model.imgsz = 128
    model.save(root / "m.pt")
    synthesize(root / "scenes", 2, seed=4, size=(160, 120))
    return root, root / "m.pt"


def _records(folder: Path) -> dict[str, dict]:
    return {p.name: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}


def test_predict_writes_json_images_and_3d(setup, capsys):
    root, weights = setup
    scenes = root / "scenes"
    code = main(["predict", str(scenes), "--weights", str(weights), *LOW, "--save-json",
                 "--save-img", "--project", str(root / "runs"), "--name", "a",
                 "--depth", str(scenes), "--camera", str(scenes / "camera.json")])
    assert code == 0
    out = capsys.readouterr().out
    assert "2 images" in out and str(root / "runs" / "a") in out
    records = _records(root / "runs" / "a")
    assert sorted(records) == ["tea_00000.json", "tea_00001.json"]  # depth maps are not images
    for record in records.values():
        VALIDATOR.validate(record)
        assert record["shoots"] and all("pose_3d" in s for s in record["shoots"])
    assert len(list((root / "runs" / "a").glob("*.jpg"))) == 2


def test_save_labelme_never_overwrites_annotations(setup, tmp_path, capsys):
    root, weights = setup
    labelled = root / "scenes" / "tea_00000.json"
    before = labelled.read_text()
    main(["predict", str(root / "scenes" / "tea_00000.jpg"), "--weights", str(weights), *LOW,
          "--save-labelme"])
    assert labelled.read_text() == before
    assert "exists; not overwritten" in capsys.readouterr().err
    fresh = tmp_path / "photo.jpg"
    fresh.write_bytes((root / "scenes" / "tea_00001.jpg").read_bytes())
    assert main(["predict", str(fresh), "--weights", str(weights), *LOW, "--save-labelme"]) == 0
    parsed, image = read_labelme(tmp_path / "photo.json", tmp_path)
    assert image is not None and len(parsed.shoots) >= 1


def test_export_then_predict_with_onnx_runtime_and_no_torch(setup):
    root, weights = setup
    assert main(["export", "--weights", str(weights)]) == 0
    onnx_path = weights.with_suffix(".onnx")
    assert onnx_path.is_file()
    main(["predict", str(root / "scenes"), "--weights", str(weights), *LOW, "--save-json",
          "--dtype", "fp32", "--project", str(root / "runs"), "--name", "torch"])
    argv = ["predict", str(root / "scenes"), "--weights", str(onnx_path), *LOW, "--save-json",
            "--project", str(root / "runs"), "--name", "onnx"]
    script = ("import sys; sys.modules['torch'] = None; from yolopc.cli import main; "
              f"sys.exit(main({json.dumps(argv)}))")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    with_torch, with_onnx = _records(root / "runs" / "torch"), _records(root / "runs" / "onnx")
    assert sorted(with_torch) == sorted(with_onnx)
    for name, record in with_torch.items():
        other = with_onnx[name]
        VALIDATOR.validate(other)
        assert [s["grade"] for s in record["shoots"]] == [s["grade"] for s in other["shoots"]]
        np.testing.assert_allclose([s["box"] for s in record["shoots"]],
                                   [s["box"] for s in other["shoots"]], atol=0.05)
        np.testing.assert_allclose([s["confidence"] for s in record["shoots"]],
                                   [s["confidence"] for s in other["shoots"]], atol=1e-3)


def test_predict_errors_are_messages(setup, tmp_path, capsys):
    root, weights = setup
    assert main(["predict", str(tmp_path / "nothing.jpg"), "--weights", str(weights)]) == 2
    assert "nothing.jpg: no such file" in capsys.readouterr().err
    assert main(["predict", str(root / "scenes"), "--weights", str(tmp_path / "x.pt")]) == 2
    assert "x.pt" in capsys.readouterr().err
    assert main(["predict", str(root / "scenes"), "--weights", str(weights), "--depth",
                 str(root / "scenes")]) == 2
    assert "--depth and --camera go together" in capsys.readouterr().err
    lone = tmp_path / "lone.pt"
    lone.write_bytes(weights.read_bytes())
    assert main(["predict", str(root / "scenes"), "--weights", str(lone), "--backend",
                 "onnx"]) == 2
    assert "yolopc export --weights" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["export", "--weights", str(weights), "--imgsz", "100"])
    assert stop.value.code == 2 and "multiple of 64" in capsys.readouterr().err


def test_int8_export_and_val_of_any_exported_model(setup, tmp_path, capsys):
    root, weights = setup
    assert main(["convert", str(root / "scenes"), str(tmp_path / "ds"), "--test-count", "1",
                 "--val-ratio", "0"]) == 0
    assert main(["export", "--weights", str(weights), "--int8"]) == 2
    assert "--int8 needs --data" in capsys.readouterr().err
    assert main(["export", "--weights", str(weights), "--int8-float", "neck"]) == 2
    assert "add --int8" in capsys.readouterr().err
    out = tmp_path / "m.onnx"
    assert main(["export", "--weights", str(weights), "--out", str(out), "--int8", "--data",
                 str(tmp_path / "ds"), "--int8-float", "nek"]) == 2
    assert "m.onnx: no module 'nek'" in capsys.readouterr().err
    assert main(["export", "--weights", str(weights), "--out", str(out), "--int8", "--data",
                 str(tmp_path / "ds"), "--calib-images", "2", "--calib-method", "minmax"]) == 0
    assert "m.int8.onnx" in capsys.readouterr().out and out.with_name("m.int8.onnx").is_file()
    metrics = {}
    for name, model in (("pt", weights), ("onnx", out), ("int8", out.with_name("m.int8.onnx"))):
        capsys.readouterr()
        assert main(["val", "--weights", str(model), "--data", str(tmp_path / "ds"), "--split",
                     "test", "--json", "--conf", "0.0001", "--project", str(tmp_path / "val"),
                     "--name", name]) == 0
        metrics[name] = json.loads(capsys.readouterr().out)
    assert set(metrics["int8"]) == set(metrics["pt"])
    assert metrics["onnx"]["instances"] == metrics["pt"]["instances"] > 0
    # the float export is the checkpoint's network: the same metrics, up to the order of
    # near-tied scores of an untrained model (the exact scoring path is checked against
    # labels in tests/engine/test_evaluate.py)
    for key in ("box_AP50", "box_AP50_95", "pose_AP50"):
        assert metrics["onnx"][key] == pytest.approx(metrics["pt"][key], abs=0.01), key
