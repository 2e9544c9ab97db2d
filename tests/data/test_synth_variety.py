"""Tests of the synthetic scenes' variety knobs and the broad corpus (``yolopc synth --broad``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from yolopc.cli import main
from yolopc.data.synth import SHOOT_DEPTH_MM, generate_scene
from yolopc.data.synth_variety import DISTANCE_RANGE, Variety, broad_variety

SIZE = (256, 192)
FX = 1.35 * SIZE[0]

# (grade, depth mm, picking point x, y, length mm) of every shoot, far first, of scenes 0-2 as
# the generator drew them before it had variety knobs: the default variety draws them still.
RECORDED = {
    (0, "normal"): [
        [("2", 579, 205.85, 59.48, 26.317), ("1", 539, 111.45, 130.79, 45.678)],
        [("2", 631, 59.52, 177.85, 41.033), ("1", 500, 13.32, 184.69, 56.929)],
        [("2", 621, 107.13, 187.51, 31.559), ("1", 559, 64.39, 151.24, 31.252)]],
    (3, "hard"): [
        [("2", 633, 216.65, 60.63, 51.895), ("2", 624, 192.81, 125.11, 34.137),
         ("1", 575, 96.2, 182.71, 38.821), ("1", 536, 87.22, 124.25, 26.629),
         ("2", 535, 68.65, 88.86, 26.377)],
        [("1", 524, 99.3, 168.02, 59.011), ("2", 516, 140.34, 109.83, 44.524)],
        [("1", 576, 165.61, 134.7, 58.244), ("2", 497, 144.77, 84.51, 26.727),
         ("2", 496, 121.53, 119.72, 58.365), ("1", 487, 164.16, 32.29, 40.199),
         ("2", 485, 74.94, 80.57, 44.079)]],
}


@pytest.mark.parametrize("key", sorted(RECORDED))
def test_default_variety_draws_the_scenes_earlier_versions_drew(key) -> None:
    seed, difficulty = key
    for index, expected in enumerate(RECORDED[key]):
        for scene in (generate_scene(index, seed, SIZE, difficulty),
                      generate_scene(index, seed, SIZE, difficulty, Variety())):
            drawn = [(s.class_name[-1], s.depth_mm, *s.keypoints["picking_point"][:2],
                      s.length_mm) for s in scene.shoots]
            assert len(drawn) == len(expected)
            for got, want in zip(drawn, expected):
                assert got[:2] == want[:2]
                assert got[2:] == pytest.approx(want[2:], abs=0.011)


def test_distance_moves_every_depth_and_shrinks_the_shoots() -> None:
    near, far = Variety(distance=0.6), Variety(distance=1.7)
    sizes = {}
    for name, variety in (("near", near), ("far", far)):
        lengths = []
        for index in range(4):
            scene = generate_scene(index, 1, SIZE, "normal", variety)
            low, high = (round(mm * variety.distance) for mm in SHOOT_DEPTH_MM)
            for shoot_id, shoot in enumerate(scene.shoots, start=1):
                assert low <= shoot.depth_mm <= high
                top, pick = shoot.keypoints["bud_top"], shoot.keypoints["picking_point"]
                # the pinhole still holds: pixels * depth / f is the shoot's real length
                length_px = math.dist(top[:2], pick[:2])
                assert length_px * shoot.depth_mm / FX == pytest.approx(shoot.length_mm)
                lengths.append(length_px)
                shown = scene.ids == shoot_id
                assert np.all(scene.depth[shown] < scene.background_depth[shown])
            bush = scene.ids == 0
            assert scene.background_depth[bush].mean() == pytest.approx(
                variety.distance * 840, rel=0.12)
        sizes[name] = np.median(lengths)
    assert sizes["near"] > 2 * sizes["far"]


def test_grade_mix_blur_and_noise() -> None:
    grades = [s.class_name for i in range(6)
              for s in generate_scene(i, 2, SIZE, "hard", Variety(bud2_share=1.0)).shoots]
    assert grades and set(grades) == {"Bud2"}
    grades = [s.class_name for i in range(6)
              for s in generate_scene(i, 2, SIZE, "hard", Variety(bud2_share=0.0)).shoots]
    assert grades and set(grades) == {"Bud1"}
    sharp = generate_scene(0, 2, SIZE, "normal", Variety(blur=0.3, noise=0.3)).image
    soft = generate_scene(0, 2, SIZE, "normal", Variety(blur=3.0, noise=0.3)).image
    # blur takes the fine detail: the mean absolute difference of neighbouring pixels drops
    def detail(image: np.ndarray) -> float:
        return float(np.abs(np.diff(image.astype(np.float64), axis=1)).mean())
    assert detail(soft) < 0.8 * detail(sharp)


@pytest.mark.parametrize("bad, message", [
    ({"distance": 0.0}, "distance"), ({"blur": -1.0}, "blur"), ({"tilt": 0.9}, "tilt"),
    ({"bud2_share": 1.5}, "bud2_share"), ({"noise": float("nan")}, "noise"),
])
def test_bad_variety_is_refused(bad: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Variety(**bad)


def test_broad_corpus_covers_every_difficulty_and_the_distance_range(tmp_path: Path,
                                                                      capsys) -> None:
    draws = [broad_variety(np.random.default_rng([0, i, 2])) for i in range(300)]
    assert {d for d, _ in draws} == {"easy", "normal", "hard"}
    distances = [v.distance for _, v in draws]
    assert DISTANCE_RANGE[0] <= min(distances) < 0.7 and 1.5 < max(distances) <= DISTANCE_RANGE[1]
    assert main(["synth", str(tmp_path), "--images", "6", "--size", "128x96", "--broad",
                 "--seed", "4"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert sum(summary["difficulty"].values()) == 6 and len(list(tmp_path.glob("*.json"))) == 7
    low, high = summary["distance"]
    assert DISTANCE_RANGE[0] <= low < high <= DISTANCE_RANGE[1]
    # the same seed and index draw the same broad scene, whatever the image count
    again = tmp_path / "again"
    assert main(["synth", str(again), "--images", "2", "--size", "128x96", "--broad",
                 "--seed", "4"]) == 0
    capsys.readouterr()
    assert (again / "tea_00001.json").read_text() == (tmp_path / "tea_00001.json").read_text()


def test_exposure_of_a_blurred_white_is_never_nan() -> None:
    """Blurring pure white by some sigmas gives values a hair above 1 in float32 (2.5 does on
    this image); the tone curve must not turn them into NaN pixels."""
    import warnings

    from yolopc.data.synth_shapes import expose_photo

    image = np.full((96, 128, 3), 255, np.uint8)
    image[40:60, 40:80] = 30
    for lighting in ("low", "high"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a NaN in the power or the cast raises
            photo = expose_photo(image, np.random.default_rng(0), 2.5, 0.0, lighting)
        assert photo.dtype == np.uint8
        if lighting == "high":
            assert photo[0, 0].min() > 200  # white stays white, not a black NaN pixel
