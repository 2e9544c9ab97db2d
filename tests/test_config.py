"""Training settings: key=value overrides, YAML files and named recipes."""

from __future__ import annotations

import pytest

from yolopc.config import RECIPES, YOLOV7_RECIPE, TrainConfig


def test_yolov7_recipe_is_one_setting_away_and_later_keys_still_win():
    config = TrainConfig().with_overrides(["recipe=yolov7", "lr0=0.02"])
    assert config.recipe == "yolov7"
    assert {k: getattr(config, k) for k in YOLOV7_RECIPE if k != "lr0"} == {
        k: v for k, v in YOLOV7_RECIPE.items() if k != "lr0"}
    assert config.lr0 == 0.02


def test_yolopc_recipe_restores_the_defaults():
    changed = TrainConfig().with_overrides(["recipe=yolov7"])
    back = changed.with_overrides(["recipe=yolopc"])
    assert {k: getattr(back, k) for k in RECIPES["yolopc"]} == {
        k: getattr(TrainConfig(), k) for k in RECIPES["yolopc"]}


def test_a_recipe_in_a_yaml_file_applies_before_its_other_settings(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_text("recipe: yolov7\nnbs: 32\nepochs: 7\n")
    config = TrainConfig.load(path)
    assert (config.optimizer, config.nbs, config.epochs) == (YOLOV7_RECIPE["optimizer"], 32, 7)
    config.save(tmp_path / "saved.yaml")
    assert TrainConfig.load(tmp_path / "saved.yaml") == config


def test_unknown_recipe_and_setting_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="recipe 'v5'"):
        TrainConfig().with_overrides(["recipe=v5"])
    with pytest.raises(ValueError, match="unknown training setting 'lr'"):
        TrainConfig().with_overrides(["lr=0.1"])


def test_settings_of_older_runs_still_read_back():
    """Runs written before ``extra`` was dropped carry ``extra: {}`` in config.yaml and in
    their checkpoints' ``train_args``; they still load (and resume)."""
    from yolopc.config import TrainConfig

    old = {**TrainConfig(epochs=7).to_dict(), "extra": {}}
    assert TrainConfig.from_dict(old).epochs == 7
    with pytest.raises(ValueError, match="unknown training settings"):
        TrainConfig.from_dict({**old, "extras": {}})
