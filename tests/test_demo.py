"""``yolopc demo``: the whole pipeline, from synthetic scenes to annotated predictions."""

import json
import subprocess
import sys
from pathlib import Path

import jsonschema

from yolopc.demo import DemoOptions, train_config
from yolopc.inference.results import load_json_schema


def test_demo_trains_evaluates_and_predicts(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "yolopc.cli", "demo", "--out", str(out), "--images", "12",
         "--size", "192x144", "--imgsz", "128", "--minutes", "0.05", "--workers", "0"],
        capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    for step in ("[1/6] synth", "[4/6] train", "[5/6] evaluate", "[6/6] predict"):
        assert step in result.stdout
    assert "pose_AP50" in result.stdout  # the metrics table was printed
    assert "starting from the weights yolo-pc-n-synth" in result.stdout  # and it says so
    assert (out / "train/weights/best.pt").is_file()
    assert (out / "train/results.png").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"box_AP50", "pose_AP50", "APK", "NME", "lighting", "occlusion"} <= set(metrics)
    records = sorted((out / "predictions").glob("*.json"))
    assert len(records) == 4 and len(list((out / "predictions").glob("*.jpg"))) == 4
    validator = jsonschema.Draft202012Validator(load_json_schema())
    for path in records:
        validator.validate(json.loads(path.read_text()))
    for path, what in (("predictions", "annotated images"), ("train/results.png", "training")):
        assert str(out / path) in result.stdout and what in result.stdout


def test_demo_steps_after_every_batch_of_8():
    config = train_config(DemoOptions(), Path("demo/dataset/dataset.yaml"))
    assert (config.batch, config.nbs, config.time_limit) == (8, 8, 5.0)
    assert train_config(DemoOptions(batch=4), Path("d.yaml")).nbs == 4  # never accumulated
    assert config.weights == "yolo-pc-n-synth"  # the shipped weights: measured better
    assert train_config(DemoOptions(weights="none"), Path("d.yaml")).weights == "none"
