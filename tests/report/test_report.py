"""``yolopc report``: what the page says about a model, checked against answers known in advance
(a backend that answers the labels, shifted or not) and shoots built by hand."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from oracle_backend import OracleBackend
from yolopc import schema
from yolopc.cli import main
from yolopc.data.dataset import TeaShootDataset
from yolopc.data.formats import Shoots
from yolopc.detections import Detections
from yolopc.models.checkpoint import checkpoint_dict, save_checkpoint
from yolopc.models.yolo_pose import YOLOPose, preset
from yolopc.report import failures as fail
from yolopc.report.collect import ImageRecord, ModelRun, collect_backend
from yolopc.report.figures import keypoint_deviations
from yolopc.report.page import write_report

IMGSZ = 128
BUD1, BUD2 = schema.CLASS_IDS["Bud1"], schema.CLASS_IDS["Bud2"]


def oracle_run(dataset_path: Path, shift: float = 0.0) -> ModelRun:
    split = TeaShootDataset(dataset_path, "train", IMGSZ)
    return collect_backend(OracleBackend(split, shift), split, f"oracle {shift:g}",
                           progress=False)


def page_images(page: Path) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', page.read_text())


def test_a_backend_that_answers_the_labels_gets_a_perfect_page(synthetic_dataset, tmp_path):
    run = oracle_run(synthetic_dataset)
    assert run.metrics["box_AP50"] == pytest.approx(1.0)
    for grade, curves in run.curves.items():  # the curve's mean is AP50
        assert np.mean(curves["box"]) == pytest.approx(
            run.metrics["per_class"][grade]["box_AP50"])
    page = write_report([run], tmp_path / "report", "train", str(synthetic_dataset))
    images = page_images(page)
    assert {"precision_recall.png", "grade_confusion.png", "keypoint_deviation.png"} <= set(images)
    assert all((page.parent / name).is_file() for name in images)
    lighting = {record.lighting for record in run.images}
    assert {f"examples_lighting_{b}.png" for b in lighting} <= set(images)  # Fig 15
    assert any(name.startswith("examples_occlusion_") for name in images)  # Fig 16
    numbers = json.loads((page.parent / "report.json").read_text())
    row = numbers["models"][0]
    assert row["box_AP50"] == pytest.approx(1.0) and row["NME"] == pytest.approx(0.0, abs=1e-4)
    assert numbers["images"] == len(run.images) == 5
    # a perfect model fails nowhere, and every keypoint lands on its truth
    assert all(n == 0 for kinds in numbers["failures"].values() for modes in kinds.values()
               for n in modes.values())
    deviation = numbers["keypoint_deviation"][run.name]
    assert sum(entry["count"] for entry in deviation.values()) > 0
    assert all(entry.get("distance_px", 0.0) == pytest.approx(0.0, abs=1e-3)
               for entry in deviation.values())
    assert {r["lighting"] for r in numbers["lighting"]} <= {b[0] for b in schema.LIGHTING_BINS}


def test_boxes_moved_off_their_shoots_are_missed_and_false(synthetic_dataset, tmp_path):
    run = oracle_run(synthetic_dataset, shift=0.6)  # IoU of a box and itself moved 0.6 w: 0.25
    found = fail.find_failures(run, fail.shoot_modes(run.images))
    shoots = sum(len(record.gt.boxes) for record in run.images)
    assert sum(f.kind == "missed" for f in found) == shoots
    assert sum(f.kind == "false" for f in found) == shoots
    assert all(f.modes == ["background"] for f in found if f.kind == "false")
    page = write_report([oracle_run(synthetic_dataset), run], tmp_path / "two", "train",
                        str(synthetic_dataset))
    assert all((page.parent / name).is_file() for name in page_images(page))
    assert any(name.startswith("failures1_") for name in page_images(page))


def _shoot(class_id: int, box, keypoints: dict, occlusion: float = 0.0):
    row = np.zeros((schema.NUM_KEYPOINTS, 3))
    for name, (x, y) in keypoints.items():
        row[schema.KEYPOINT_INDEX[name]] = (x, y, schema.VISIBLE)
    return class_id, np.asarray(box, float), row, occlusion


def _record(tmp_path: Path, shoots: list, pred: Detections | None = None) -> ImageRecord:
    image = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    path = tmp_path / "scene.png"
    cv2.imwrite(str(path), image)
    gt = Shoots(np.array([s[0] for s in shoots]), np.stack([s[1] for s in shoots]),
                np.stack([s[2] for s in shoots]), np.array([s[3] for s in shoots]))
    return ImageRecord(path, 320, 240, gt, pred or Detections(), "normal")


def test_failure_modes_follow_their_rules(tmp_path):
    upright = {"bud_top": (60, 20), "leaf1_top": (80, 40), "leaf1_base": (60, 40),
               "picking_point": (60, 90)}
    shoots = [
        _shoot(BUD1, (40, 15, 90, 95), upright),  # other
        _shoot(BUD1, (0, 100, 40, 180), {k: (x - 40, y + 85) for k, (x, y) in upright.items()}),
        _shoot(BUD1, (150, 50, 200, 100), {"bud_top": (175, 70), "picking_point": (178, 80),
                                           "leaf1_top": (195, 55), "leaf1_base": (176, 72)}),
        _shoot(BUD1, (220, 100, 270, 180), {k: (x + 180, y + 85) for k, (x, y) in
                                            upright.items()}, occlusion=0.45),
        _shoot(BUD1, (250, 20, 258, 28), {"bud_top": (254, 20), "picking_point": (254, 28)}),
    ]
    modes = fail.shoot_modes([_record(tmp_path, shoots)])[0]
    assert "truncation" in modes[1]  # its box starts at x = 0
    assert "near-vertical" in modes[2]  # a 10 px line in a 50 px box
    assert "occlusion" in modes[3]  # 45% hidden: moderate
    assert "tiny" in modes[4]  # the smallest of five: within the lowest 10%
    assert "occlusion" not in modes[0] and "truncation" not in modes[0]


def test_deviation_and_wrong_grade_by_hand(tmp_path):
    keypoints = {"bud_top": (60, 20), "leaf1_top": (80, 40), "leaf1_base": (60, 40),
                 "picking_point": (60, 90)}
    record = _record(tmp_path, [_shoot(BUD1, (40, 20, 90, 100), keypoints),
                                _shoot(BUD1, (150, 20, 200, 100), keypoints)])
    moved = record.gt.keypoints.copy()
    moved[..., 0] += 3.0
    moved[..., 1] -= 4.0
    moved[..., 2] = 0.9
    record.pred = Detections(np.array([BUD1, BUD2]), np.array([0.9, 0.8]),
                             record.gt.boxes.copy(), moved)
    run = ModelRun("hand", "", {"box_conf": 0.5}, {}, [record])
    deviations = keypoint_deviations(run)
    size = np.sqrt(50 * 80)
    picking = deviations["picking_point"]
    # the Bud2 detection of a Bud1 shoot is matched too: both shoots count
    assert picking["px"] == pytest.approx(np.array([[3.0, -4.0], [3.0, -4.0]]))
    assert picking["norm"] == pytest.approx(np.array([[3.0, -4.0], [3.0, -4.0]]) / size)
    assert len(deviations["leaf2_top"]["px"]) == 0  # no Bud1 owns it
    found = fail.find_failures(run, fail.shoot_modes(run.images))
    assert [f.kind for f in found] == ["wrong grade"]  # 5 px / 63 px is no keypoint error
    assert found[0].gt == 1 and found[0].det == 1


def test_report_command_writes_the_page_and_its_json(synthetic_dataset, tmp_path, capsys):
    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "exp" / "weights" / "best.pt",
                              checkpoint_dict(YOLOPose(preset("yolo-pc-n")), imgsz=IMGSZ))
    out = tmp_path / "report"
    assert main(["report", "--weights", str(weights), "--data", str(synthetic_dataset),
                 "--split", "train", "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out
    models = json.loads(printed.splitlines()[0])
    assert models[0]["model"] == "exp" and models[0]["params_M"] > 1.0
    assert (out / "index.html").is_file() and (out / "report.json").is_file()
    assert "gradcam.png" in page_images(out / "index.html")  # a checkpoint gets heatmaps
    assert main(["report", "--weights", str(tmp_path / "nothing.pt"), "--data",
                 str(synthetic_dataset), "--out", str(out)]) == 2
    assert "nothing.pt" in capsys.readouterr().err
