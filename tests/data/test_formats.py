"""YOLO-pose rows and COCO entries."""

import numpy as np
import pytest

from yolopc import schema
from yolopc.data import formats


def _shoots() -> formats.Shoots:
    kpts = np.zeros((2, 6, 3))
    kpts[0, [0, 1, 3, 5]] = [[20, 10, 2], [30, 20, 1], [20, 30, 2], [20, 45, 2]]
    kpts[1] = [[60, 5, 2], [75, 20, 2], [45, 30, 2], [60, 25, 2], [60, 40, 1], [60, 55, 2]]
    return formats.Shoots.stack([0, 1], [[10, 5, 35, 50], [40, 2, 80, 58]], list(kpts),
                                [0.1, None])


def test_yolo_rows_round_trip():
    shoots = _shoots()
    text = formats.format_yolo_rows(shoots, 100, 60)
    back = formats.parse_yolo_rows(text, 100, 60)
    assert back.classes.tolist() == [0, 1]
    assert back.boxes == pytest.approx(shoots.boxes, abs=1e-3)
    assert back.keypoints == pytest.approx(shoots.keypoints, abs=1e-3)


def test_absent_slots_are_written_as_zeros():
    row = formats.format_yolo_rows(_shoots(), 100, 60).splitlines()[0].split()
    kpts = np.asarray(row[5:], float).reshape(6, 3)
    assert (kpts[[2, 4]] == 0).all()


def test_malformed_row_names_the_file_and_line():
    with pytest.raises(ValueError, match=r"a\.txt:2: expected 23 values"):
        formats.parse_yolo_rows(VALID_ROW + "\n0 0.5 0.5", 10, 10, source="a.txt")
    with pytest.raises(ValueError, match="class id 7"):
        formats.parse_yolo_rows("7" + VALID_ROW[1:], 10, 10)
    with pytest.raises(ValueError, match=r"a\.txt:1: bud_top visibility 0.5 is not 0, 1 or 2"):
        formats.parse_yolo_rows("0 " + "0.5 " * 22, 10, 10, source="a.txt")


VALID_ROW = "0 0.5 0.5 0.4 0.6" + " 0.5 0.5 2" * 6


def test_coco_annotations_use_area_w_times_h_and_occlusion():
    anns = formats.coco_annotations(_shoots(), image_id=3, first_id=10)
    assert [a["id"] for a in anns] == [10, 11]
    assert anns[0]["area"] == 25 * 45
    assert anns[0]["bbox"] == [10, 5, 25, 45]
    assert anns[0]["num_keypoints"] == 4
    assert anns[0]["occlusion_level"] == "light"
    assert anns[1]["occlusion"] is None and anns[1]["occlusion_level"] == "unknown"
    back = formats.shoots_from_coco(anns)
    assert back.boxes == pytest.approx(_shoots().boxes)
    assert np.isnan(back.occlusion[1])


def test_categories_name_all_six_slots_and_their_owners():
    cats = formats.coco_categories()
    assert [c["id"] for c in cats] == [1, 2]
    assert cats[0]["keypoints"] == list(schema.KEYPOINT_NAMES)
    assert cats[0]["class_keypoints"] == list(schema.CLASS_KEYPOINTS["Bud1"])


def test_dataset_yaml_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="yolopc convert"):
        formats.load_dataset_yaml(tmp_path)
    (tmp_path / "dataset.yaml").write_text("names: [a, b]\nkpt_shape: [17, 3]\n")
    with pytest.raises(ValueError, match=r"kpt_shape must be \[6, 3\]"):
        formats.load_dataset_yaml(tmp_path)


def test_label_dir_mirrors_image_dir(tmp_path):
    assert formats.label_dir_for(tmp_path / "images" / "train") == tmp_path / "labels" / "train"
