"""Results: the JSON of docs/design.md section 7 (checked by the shipped JSON Schema), drawing and
Labelme files that ``yolopc convert`` reads back."""

import copy
import json

import cv2
import jsonschema
import numpy as np
import pytest

from yolopc import schema
from yolopc.data.labelme import read_labelme
from yolopc.detections import Detections
from yolopc.inference.results import Results, load_json_schema

VALIDATOR = jsonschema.Draft202012Validator(load_json_schema())


def two_shoots() -> Results:
    """A Bud1 leaning right and an upright Bud2, in a 320 x 240 image."""
    keypoints = np.zeros((2, 6, 3))
    # Bud1: picking point (100, 200) -> bud top (160, 140): leans right by 45 degrees.
    keypoints[0, [0, 1, 3, 5]] = [[160, 140, 0.9], [180, 170, 0.8], [130, 170, 0.9],
                                  [100, 200, 0.7]]
    keypoints[0, [2, 4]] = [[11, 11, 0.9], [12, 12, 0.9]]  # Bud1 does not own these slots
    keypoints[1] = [[250, 40, 0.9], [280, 80, 0.9], [220, 100, 0.9], [250, 90, 0.9],
                    [250, 120, 0.3], [250, 150, 0.9]]  # leaf2_base below kpt_conf
    shoots = Detections(boxes=np.array([[90, 130, 190, 210], [210, 30, 290, 160]], float),
                       scores=np.array([0.8, 0.6]), classes=np.array([0, 1]),
                       keypoints=keypoints)
    return Results("field/a.jpg", 320, 240, shoots, kpt_conf=0.5,
                   original=np.full((240, 320, 3), 90, np.uint8))


def test_json_follows_the_schema_with_only_the_class_keypoints():
    record = json.loads(two_shoots().to_json())
    VALIDATOR.validate(record)
    bud1, bud2 = record["shoots"]
    assert bud1["grade"] == "Bud1" and set(bud1["keypoints"]) == {
        "bud_top", "leaf1_top", "leaf1_base", "picking_point"}
    assert "leaf2_spread_deg" not in bud1["pose"]
    assert bud1["pose"]["overall_angle_deg"] == pytest.approx(45.0)
    assert bud1["picking_point"] == [100.0, 200.0]
    assert bud2["keypoints"]["leaf2_base"] == [250.0, 120.0, 0.3]  # reported with its conf
    assert bud2["pose"]["missing_keypoints"] == ["leaf2_base"]
    assert bud2["pose"]["leaf2_spread_deg"] is None  # needs leaf2_base
    assert bud2["pose"]["overall_angle_deg"] == pytest.approx(0.0)
    assert bud1["picking_point_3d_mm"] is None and bud1["pose_3d"] is None


def test_the_schema_rejects_what_the_design_forbids():
    record = two_shoots().to_dict()
    leaky = copy.deepcopy(record)
    leaky["shoots"][0]["keypoints"]["leaf2_top"] = [1.0, 2.0, 0.5]
    wrong_id = copy.deepcopy(record)
    wrong_id["shoots"][1]["class_id"] = 0
    no_box = copy.deepcopy(record)
    del no_box["shoots"][0]["box"]
    for bad in (leaky, wrong_id, no_box):
        assert not VALIDATOR.is_valid(bad)


def test_labelme_file_reads_back_as_the_same_shoots(tmp_path):
    results = two_shoots()
    cv2.imwrite(str(tmp_path / "a.jpg"), results.original)
    (tmp_path / "a.json").write_text(json.dumps(results.to_labelme("a.jpg")))
    parsed, image = read_labelme(tmp_path / "a.json", tmp_path)
    assert image is not None and not parsed.problems
    shoots = parsed.shoots
    assert shoots.classes.tolist() == [0, 1]
    np.testing.assert_allclose(shoots.boxes, results.boxes)
    bud2 = shoots.keypoints[1]
    assert bud2[schema.KEYPOINT_INDEX["leaf2_base"], 2] == schema.ABSENT  # below kpt_conf
    np.testing.assert_allclose(bud2[0, :2], [250, 40])
    assert (shoots.keypoints[0, [2, 4]] == 0).all()


@pytest.mark.parametrize("size", [(320, 240), (3840, 2160)])
def test_plot_draws_boxes_lines_and_angle_readably(size):
    width, height = size
    results = two_shoots()
    factor = min(width / 320, height / 240)
    results.shoots.boxes *= factor
    results.shoots.keypoints[..., :2] *= factor
    results.width, results.height = width, height
    results.original = np.full((height, width, 3), 90, np.uint8)
    canvas = results.plot()
    assert canvas.shape == (height, width, 3) and (results.original == 90).all()
    changed = (canvas != 90).any(axis=2)
    # The label under the Bud1 box (the angle text) covers a band that grows with the image.
    x1, y2 = int(results.boxes[0, 0]), int(results.boxes[0, 3])
    band = changed[y2 + 1: y2 + int(12 * factor), x1: x1 + int(30 * factor)]
    assert band.mean() > 0.5
    cyan = np.array(schema.COLOURS_RGB["cyan"][::-1])
    assert (np.abs(canvas.astype(int) - cyan).sum(axis=2) < 10).sum() > 20 * factor
