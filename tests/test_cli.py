"""The ``yolopc`` command line, run as users run it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from yolopc.cli import main


def test_synth_convert_augment_analyze_from_the_command_line(tmp_path, capsys):
    labelme, dataset = tmp_path / "labelme", tmp_path / "ds"
    assert main(["synth", str(labelme), "--images", "6", "--seed", "3", "--size", "192x160",
                 "--difficulty", "easy"]) == 0
    assert len(list(labelme.glob("tea_*.json"))) == 6
    assert len(list(labelme.glob("tea_*_depth.png"))) == 6
    assert (labelme / "camera.json").exists()
    assert main(["convert", str(labelme), str(dataset), "--test-count", "1"]) == 0
    assert main(["augment", str(dataset / "dataset.yaml"), "--target", "9",
                 "--methods", "rotation", "horizontal_flip"]) == 0
    assert len(list((dataset / "images/train").iterdir())) == 9
    capsys.readouterr()
    assert main(["analyze", "dataset", str(dataset), "--json", "--samples", "2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["splits"]["train"]["images"] == 9
    assert (dataset / "analysis" / "samples_train.jpg").exists()


def test_bad_input_gives_a_message_not_a_traceback(tmp_path, capsys):
    assert main(["convert", str(tmp_path / "missing"), str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert "no such folder" in err and "Traceback" not in err
    assert main(["analyze", "dataset", str(tmp_path)]) == 2
    assert "dataset.yaml" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # argparse refuses it, naming the option
        main(["synth", str(tmp_path / "s"), "--images", "0"])
    assert stop.value.code == 2 and "--images: 0 must be at least 1" in capsys.readouterr().err


def test_augment_below_the_originals_is_refused(tmp_path, capsys):
    main(["synth", str(tmp_path / "l"), "--images", "4", "--size", "128x128"])
    main(["convert", str(tmp_path / "l"), str(tmp_path / "ds"), "--test-count", "0"])
    assert main(["augment", str(tmp_path / "ds"), "--target", "1"]) == 2
    assert "below" in capsys.readouterr().err


@pytest.mark.parametrize(("args", "yaml_text", "weights"), [
    ([], None, "yolo-pc-n-synth"),  # nothing named: the shipped pretrained nano
    (["--model", "yolo-pc-n"], None, None),  # a preset: from scratch
    (["--model", "ghost-n"], None, None),
    (["--weights", "none"], None, "none"),
    (["--weights", "my.pt"], None, "my.pt"),
    (["weights=none"], None, "none"),
    (["model=yolo-pc-s"], None, None),
    ([], "epochs: 3\n", "yolo-pc-n-synth"),
    ([], "model: yolo-pc-n\nweights: null\n", None),  # a run's config.yaml replays as it was
])
def test_train_starts_from_the_shipped_weights_unless_told_otherwise(
        tmp_path, monkeypatch, capsys, args, yaml_text, weights):
    import yolopc.engine.fit as fit_module

    seen = []
    monkeypatch.setattr(fit_module, "fit", lambda config: seen.append(config) or tmp_path)
    if yaml_text is not None:
        (tmp_path / "settings.yaml").write_text(yaml_text)
        args = [*args, "--config", str(tmp_path / "settings.yaml")]
    assert main(["train", "--data", "d.yaml", *args]) == 0
    assert seen[0].weights == weights
    said = "starting from the shipped weights yolo-pc-n-synth" in capsys.readouterr().out
    assert said == (weights == "yolo-pc-n-synth")


def test_train_without_data_is_refused_before_anything_starts(capsys):
    assert main(["train", "--epochs", "1"]) == 2
    out, err = capsys.readouterr()
    assert "--data is required" in err and "starting from" not in out


def test_demo_command_defaults_are_the_demo_options():
    from dataclasses import asdict

    from yolopc.cli import build_parser
    from yolopc.demo import DemoOptions

    args = vars(build_parser().parse_args(["demo"]))
    options = asdict(DemoOptions())
    shared = set(args) & set(options)
    assert {"out", "minutes", "images", "size", "imgsz", "batch", "difficulty", "workers",
            "seed"} <= shared
    assert {k: args[k] for k in shared} == {k: options[k] for k in shared}


def test_val_reports_the_picking_point_in_mm_from_the_datasets_depth_maps(
        synthetic_dataset, tmp_path, monkeypatch, capsys):
    from oracle_backend import OracleBackend
    from yolopc.data.dataset import TeaShootDataset
    from yolopc.inference import predictor

    def oracle(*args, **kwargs):
        return OracleBackend(TeaShootDataset(synthetic_dataset, "train", 128))

    monkeypatch.setattr(predictor, "load_backend", oracle)
    command = ["val", "--weights", str(tmp_path / "oracle.onnx"), "--data",
               str(synthetic_dataset), "--split", "train", "--project", str(tmp_path / "val")]
    capsys.readouterr()
    assert main([*command, "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    mm = metrics["picking_point_mm"]
    assert mm["count"] == metrics["picking_point_px"]["count"] == metrics["instances"] > 0
    assert mm["no_depth"] == 0 and mm["median"] < 0.01
    assert metrics["grade_confusion"]["double_graded"] == 0
    assert main(command) == 0
    text = capsys.readouterr().out
    assert "mm median" in text and "Grade confusion" in text


def test_val_checkpoint_reads_the_depth_maps_it_is_given(synthetic_dataset, tmp_path, capsys):
    import cv2
    import numpy as np

    from yolopc.api import YOLOPC

    weights = YOLOPC.from_preset("ghost-n").save(tmp_path / "tiny.pt")
    cv2.imwrite(str(tmp_path / "tea_00000_depth.png"), np.full((10, 12), 500, np.uint16))
    command = ["val", "--weights", str(weights), "--data", str(synthetic_dataset), "--split",
               "train", "--imgsz", "64", "--json", "--project", str(tmp_path / "val")]
    assert main([*command, "--depth", str(tmp_path)]) == 2
    assert "tea_00000_depth.png: depth map is 12x10" in capsys.readouterr().err
    assert main([*command, "--camera", str(tmp_path / "none.json")]) == 2
    assert "no camera intrinsics" in capsys.readouterr().err
    assert main(["val", "--gt", "a.json", "--predictions", "b.json", "--depth", "d"]) == 2
    assert "--depth DIR and --camera FILE go together" in capsys.readouterr().err


def test_val_of_a_results_file_reports_the_picking_point_in_mm(synthetic_dataset, tmp_path,
                                                                 capsys):
    """Another model's COCO results scored with the split's depth maps: the labels themselves
    are 0 mm off; every picking point moved 4 px to the right is off by 4 px and, at the depth
    under it, by 4 * depth / fx mm (the fronto-parallel shift of a pinhole camera), give or take
    the depth read a few pixels around the point."""
    import cv2
    import numpy as np
    truth = synthetic_dataset / "annotations" / "train.json"
    document = json.loads(truth.read_text())
    results = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                "score": 1.0, "keypoints": list(a["keypoints"])} for a in document["annotations"]]
    exact, moved = tmp_path / "exact.json", tmp_path / "moved.json"
    exact.write_text(json.dumps(results))
    for result in results:
        result["keypoints"][15] += 4.0  # slot 5, the picking point: x
    moved.write_text(json.dumps(results))
    command = ["val", "--gt", str(truth), "--depth", str(synthetic_dataset / "depth" / "train"),
               "--camera", str(synthetic_dataset / "camera.json"), "--json"]
    capsys.readouterr()
    assert main([*command, "--predictions", str(exact)]) == 0
    mm = json.loads(capsys.readouterr().out)["picking_point_mm"]
    assert mm["count"] == len(results) > 0 and mm["no_depth"] == 0 and mm["median"] < 0.01
    assert main(["val", "--gt", str(truth), "--predictions", str(exact), "--data",
                 str(synthetic_dataset), "--split", "train", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["picking_point_mm"] == mm  # the dataset's maps
    assert main([*command, "--predictions", str(moved)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["picking_point_px"]["median"] == pytest.approx(4.0, abs=1e-6)
    fx = json.loads((synthetic_dataset / "camera.json").read_text())["fx"]
    names = {image["id"]: Path(image["file_name"]).stem for image in document["images"]}
    expected = []
    for ann in document["annotations"]:
        x, y = ann["keypoints"][15:17]
        depth = cv2.imread(str(synthetic_dataset / "depth" / "train"
                               / f"{names[ann['image_id']]}_depth.png"), cv2.IMREAD_UNCHANGED)
        expected.append(4.0 * float(depth[round(y), round(x)]) / fx)
    assert metrics["picking_point_mm"]["median"] == pytest.approx(np.median(expected), rel=0.25)
    assert main(["val", "--gt", str(truth), "--predictions", str(exact), "--depth",
                 str(tmp_path / "none"), "--camera", str(synthetic_dataset / "camera.json")]) == 2
    assert "none: no such folder of depth maps" in capsys.readouterr().err


def test_val_gives_each_shoot_one_grade_unless_asked_for_per_class_nms(
        synthetic_dataset, tmp_path, monkeypatch, capsys):
    """A model that reports every shoot twice, as its grade (score 0.5) and as the other one
    (0.6): NMS across grades keeps one detection a shoot, with the better score's grade;
    ``--per-class-nms`` keeps both, and at the best-F1 confidence every shoot has both."""
    import numpy as np

    from oracle_backend import NC, OracleBackend
    from yolopc.data.dataset import TeaShootDataset
    from yolopc.inference import predictor

    class TwoGrades(OracleBackend):
        def __call__(self, images: np.ndarray) -> np.ndarray:
            rows = super().__call__(images)
            other = rows.copy()
            shoot = other[..., 4] > 0
            other[..., 5:5 + NC] = np.where(shoot[..., None], 0.6 * (1 - rows[..., 5:5 + NC]), 0)
            rows[..., 5:5 + NC] *= 0.5
            return np.concatenate([rows, other], axis=1)

    monkeypatch.setattr(predictor, "load_backend", lambda *a, **k: TwoGrades(
        TeaShootDataset(synthetic_dataset, "train", 128)))
    command = ["val", "--weights", str(tmp_path / "m.onnx"), "--data", str(synthetic_dataset),
               "--split", "train", "--json", "--project", str(tmp_path / "val")]
    found = {}
    for extra in ([], ["--per-class-nms"]):
        capsys.readouterr()
        assert main([*command, *extra]) == 0
        found[bool(extra)] = json.loads(capsys.readouterr().out)["grade_confusion"]
    matrix = found[False]["matrix"]
    shoots = sum(sum(row.values()) for row in matrix.values())
    assert matrix["Bud1"]["Bud2"] + matrix["Bud2"]["Bud1"] == shoots > 0  # the 0.6 grade won
    assert found[False]["double_graded"] == 0
    assert found[False]["false_positives"] == {"Bud1": 0, "Bud2": 0}
    assert found[True]["double_graded"] == shoots


def test_val_with_test_time_flip_runs_the_network_on_both_views(
        synthetic_dataset, tmp_path, monkeypatch, capsys):
    from yolopc.api import YOLOPC
    from yolopc.inference import tta

    calls = []
    forward = tta.FlipAugmented.__call__
    monkeypatch.setattr(tta.FlipAugmented, "__call__",
                        lambda self, images: calls.append(len(images)) or forward(self, images))
    weights = YOLOPC.from_preset("ghost-n").save(tmp_path / "tiny.pt")
    assert main(["val", "--weights", str(weights), "--data", str(synthetic_dataset), "--split",
                 "train", "--imgsz", "64", "--tta", "--fuse-keypoints", "0.6", "--json",
                 "--project", str(tmp_path / "val")]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert sum(calls) == metrics["images"] > 0 and "picking_point_px" in metrics
