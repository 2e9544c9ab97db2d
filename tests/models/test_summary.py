"""``yolopc info``: what a model costs."""

import json

import pytest

from yolopc import YOLOPC
from yolopc.cli import main


def test_groups_add_up_to_the_whole_model():
    info = YOLOPC.from_preset("yolo-pc-n", kpt_detail=0).info(128)
    assert sum(row["params"] for row in info["groups"]) == info["params"]
    assert sum(row["gflops"] for row in info["groups"]) == pytest.approx(info["gflops"], abs=0.01)
    detail = YOLOPC.from_preset("yolo-pc-n").info(128)  # the nano reads stride-4 detail
    assert sum(row["params"] for row in detail["groups"]) == detail["params"] > info["params"]
    assert "keypoint detail" in [row["group"] for row in detail["groups"]]
    assert "keypoint detail" not in [row["group"] for row in info["groups"]]
    assert [o["stride"] for o in info["outputs"]] == [8, 16, 32]  # the nano has three levels
    assert info["outputs"][0]["shape"] == [1, 3, 16, 16, 25]


def test_info_json_from_the_command_line(capsys, tmp_path):
    assert main(["info", "--model", "ghost-n", "--imgsz", "128", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["params"] > 0 and info["gflops"] > 0
    path = tmp_path / "m.pt"
    YOLOPC.from_preset("ghost-n").save(path)
    assert main(["info", "--weights", str(path), "--imgsz", "128", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"] == info["params"]
    assert main(["info", "--model", "yolo-pc-xl"]) == 2
    assert "unknown model preset" in capsys.readouterr().err
