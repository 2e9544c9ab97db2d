"""yolopc analyze assignment: the loss's targets, drawn and decoded back, for every assigner."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from yolopc.cli import main
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.synth import synthesize


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("assign")
    synthesize(root / "labelme", 6, seed=2, size=(320, 240), difficulty="easy")
    convert_labelme(root / "labelme", root / "ds", ConvertOptions(test_count=0, val_ratio=0),
                    progress=False)
    return root / "ds"


@pytest.mark.parametrize("assigner", ["static", "simota", "tal"])
def test_every_assigned_target_decodes_back_from_its_cell(dataset, tmp_path, capsys, assigner):
    out = tmp_path / "assignment.jpg"
    assert main(["analyze", "assignment", str(dataset), f"assigner={assigner}", "--imgsz",
                 "256", "--images", "3", "--model", "ghost-n", "--out", str(out),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["assigner"] == assigner and report["targets"] > 0
    assigned = sum(level["assigned"] for level in report["levels"])
    assert assigned >= report["targets"]  # every target learns somewhere
    for level in report["levels"]:
        assert level["unreachable"] == 0
        assert level["box_error_px"] < 1e-6 and level["keypoint_error_px"] < 1e-6
    positives = report["positives_per_target"]
    assert sum(positives.values()) == pytest.approx(assigned / report["targets"])
    picture = cv2.imread(str(out))
    assert picture.shape[1] >= 256 * (1 + len(report["levels"]))  # the batch, then each level
