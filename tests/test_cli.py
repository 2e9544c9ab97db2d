"""The ``yolopc`` command line, run as users run it."""

from __future__ import annotations

import json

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
    assert main(["synth", str(tmp_path / "s"), "--images", "0"]) == 2
    assert "error" in capsys.readouterr().err


def test_augment_below_the_originals_is_refused(tmp_path, capsys):
    main(["synth", str(tmp_path / "l"), "--images", "4", "--size", "128x128"])
    main(["convert", str(tmp_path / "l"), str(tmp_path / "ds"), "--test-count", "0"])
    assert main(["augment", str(tmp_path / "ds"), "--target", "1"]) == 2
    assert "below" in capsys.readouterr().err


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
