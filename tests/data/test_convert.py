"""Labelme -> dataset conversion: what users judge first."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from labelme_builders import bud1, bud2, make_image, point, rectangle, write_labelme

from yolopc import schema
from yolopc.cli import main
from yolopc.data import formats
from yolopc.data.convert import ConvertOptions, convert_labelme


@pytest.fixture
def labelme_dir(tmp_path: Path) -> Path:
    return tmp_path / "labelme"


def convert(src: Path, dst: Path, **kwargs) -> tuple:
    report = convert_labelme(src, dst, ConvertOptions(**kwargs), progress=False)
    manifest = json.loads((dst / "manifest.json").read_text()) if report.written else None
    return report, manifest


def all_shoots(dst: Path) -> dict[str, formats.Shoots]:
    """Output stem -> shoots, read back from the COCO files of every split."""
    result = {}
    for split in formats.SPLITS:
        doc = json.loads((dst / "annotations" / f"{split}.json").read_text())
        for image in doc["images"]:
            anns = [a for a in doc["annotations"] if a["image_id"] == image["id"]]
            result[Path(image["file_name"]).stem] = formats.shoots_from_coco(anns)
    return result


def kinds(problems) -> list[str]:
    return sorted(p.kind for p in problems)


def test_grouped_shoots_are_written_as_yolo_rows_and_coco(labelme_dir, tmp_path):
    shapes = bud1(10, 10, group_id=1) + bud2(100, 20, group_id=2)
    write_labelme(labelme_dir, "photo", shapes)
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert report.problems == []
    label = (tmp_path / "ds/labels/train/photo.txt").read_text().split("\n")
    rows = [list(map(float, r.split())) for r in label if r]
    assert [r[0] for r in rows] == [0, 1]
    bud1_row = rows[0]
    assert bud1_row[1:5] == pytest.approx([30 / 320, 50 / 240, 40 / 320, 80 / 240], abs=1e-6)
    kpts = np.asarray(bud1_row[5:]).reshape(6, 3)
    assert kpts[schema.KEYPOINT_INDEX["bud_top"]] == pytest.approx([30 / 320, 15 / 240, 2])
    for absent in ("leaf2_top", "leaf2_base"):
        assert list(kpts[schema.KEYPOINT_INDEX[absent]]) == [0, 0, 0]
    doc = json.loads((tmp_path / "ds/annotations/train.json").read_text())
    ann = doc["annotations"][1]
    assert ann["category_id"] == schema.coco_category_id(1)
    assert ann["bbox"] == [100, 20, 50, 100]
    assert ann["area"] == 50 * 100
    assert ann["num_keypoints"] == 6
    assert doc["images"][0]["lighting"] == schema.lighting_bin(doc["images"][0]["mean_grey"])
    assert manifest["counts"]["shoots"] == {"Bud1": 1, "Bud2": 1}


def test_dataset_yaml_trains_in_ultralytics_without_loss_sigmas(labelme_dir, tmp_path):
    write_labelme(labelme_dir, "a", bud1(10, 10, 1))
    convert(labelme_dir, tmp_path / "ds", eval_oks_sigmas=(0.05,) * 5 + (0.08,))
    data = yaml.safe_load((tmp_path / "ds/dataset.yaml").read_text())
    assert data["kpt_shape"] == [6, 3]
    assert data["flip_idx"] == [0, 1, 2, 3, 4, 5]
    assert data["names"] == {0: "Bud1", 1: "Bud2"}
    assert "kpt_oks_sigmas" not in data
    assert data["eval_oks_sigmas"] == [0.05] * 5 + [0.08]
    assert data["class_keypoints"]["Bud1"] == ["bud_top", "leaf1_top", "leaf1_base",
                                              "picking_point"]
    assert Path(data["path"]).is_absolute()
    for split in formats.SPLITS:
        assert (tmp_path / "ds" / data[split]).is_dir()
    info = formats.load_dataset_yaml(tmp_path / "ds")
    assert info.eval_oks_sigmas[-1] == 0.08


def test_moved_or_copied_dataset_reads_its_own_files(labelme_dir, tmp_path):
    import shutil

    write_labelme(labelme_dir, "a", bud1(10, 10, 1))
    convert(labelme_dir, tmp_path / "ds")
    shutil.copytree(tmp_path / "ds", tmp_path / "copy")
    assert formats.load_dataset_yaml(tmp_path / "copy").root == (tmp_path / "copy").resolve()
    (tmp_path / "ds").rename(tmp_path / "moved")
    info = formats.load_dataset_yaml(tmp_path / "moved/dataset.yaml")
    assert info.root == (tmp_path / "moved").resolve()


def test_pycocotools_loads_and_scores_the_converted_files(labelme_dir, tmp_path):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    for i in range(4):
        write_labelme(labelme_dir, f"img{i}", bud1(10 + i, 10, 1) + bud2(100, 20 + i, 2),
                      seed=i)
    convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    gt = COCO(str(tmp_path / "ds/annotations/train.json"))
    assert len(gt.getImgIds()) == 4
    assert len(gt.getAnnIds()) == 8
    detections = [dict(a, score=1.0) for a in gt.dataset["annotations"]]
    evaluator = COCOeval(gt, gt.loadRes(detections), "keypoints")
    evaluator.params.kpt_oks_sigmas = np.asarray(schema.DEFAULT_EVAL_OKS_SIGMAS)
    evaluator.evaluate()
    evaluator.accumulate()
    evaluator.summarize()
    assert evaluator.stats[0] == pytest.approx(1.0)


def test_points_without_group_id_go_to_the_box_that_lacks_them(labelme_dir, tmp_path):
    # Two overlapping Bud1 boxes; the second Bud_top lies in both boxes, nearer the first
    # box's centre, but the first box already has one.
    shapes = [
        rectangle("Bud1", 0, 0, 60, 100),
        rectangle("Bud1", 40, 0, 100, 100),
        point("Bud_top", 20, 50),
        point("Bud_top", 55, 50),
        point("Picking point", 80, 90),
    ]
    write_labelme(labelme_dir, "overlap", shapes)
    report, _ = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert report.problems == []
    shoots = all_shoots(tmp_path / "ds")["overlap"]
    top = schema.KEYPOINT_INDEX["bud_top"]
    assert shoots.keypoints[0, top, :2] == pytest.approx([20, 50])
    assert shoots.keypoints[1, top, :2] == pytest.approx([55, 50])
    assert shoots.keypoints[1, schema.KEYPOINT_INDEX["picking_point"], :2] == pytest.approx(
        [80, 90])


def test_second_leaf_point_prefers_the_bud2_that_owns_it(labelme_dir, tmp_path):
    shapes = [rectangle("Bud1", 0, 0, 60, 100), rectangle("Bud2", 30, 0, 120, 100),
              point("Second leaf_top", 35, 50)]
    write_labelme(labelme_dir, "own", shapes)
    report, _ = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert report.problems == []
    shoots = all_shoots(tmp_path / "ds")["own"]
    assert shoots.keypoints[1, schema.KEYPOINT_INDEX["leaf2_top"], 2] == schema.VISIBLE


def test_label_variants_and_user_maps_are_accepted(labelme_dir, tmp_path):
    shapes = [
        rectangle("bud1", 10, 10, 90, 150, 1),
        point("bud top", 50, 15, 1),
        point("first_leaf_top", 80, 40, 1),
        point("FIRST-LEAF-BOTTOM", 50, 60, 1),
        point("pickpt", 50, 140, 1),
        rectangle("BUD 2", 150, 10, 250, 200, 2),
        point("SECOND LEAF BOTTOM", 200, 100, 2),
        point("Second_Leaf_Top", 160, 80, 2),
    ]
    write_labelme(labelme_dir, "variants", shapes)
    report, _ = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0,
                        label_map={"pickpt": "Picking point"})
    assert report.problems == []
    shoots = all_shoots(tmp_path / "ds")["variants"]
    assert list(shoots.classes) == [0, 1]
    assert (shoots.keypoints[0, [0, 1, 3, 5], 2] == schema.VISIBLE).all()
    assert (shoots.keypoints[1, [2, 4], 2] == schema.VISIBLE).all()


def test_bad_user_map_target_is_a_clear_error(labelme_dir, tmp_path):
    write_labelme(labelme_dir, "a", bud1(10, 10, 1))
    with pytest.raises(ValueError, match="not one of"):
        convert(labelme_dir, tmp_path / "ds", label_map={"tip": "Tip"})


def test_rectangles_in_any_corner_order_and_occluded_flags(labelme_dir, tmp_path):
    shapes = [rectangle("Bud1", 90, 150, 10, 10, 1, description="occlusion=0.23"),
              point("Bud_top", 50, 15, 1, occluded=True), point("Picking point", 50, 140, 1)]
    write_labelme(labelme_dir, "corners", shapes)
    convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    shoots = all_shoots(tmp_path / "ds")["corners"]
    assert shoots.boxes[0] == pytest.approx([10, 10, 90, 150])
    assert shoots.keypoints[0, 0, 2] == schema.OCCLUDED
    assert shoots.keypoints[0, 5, 2] == schema.VISIBLE
    assert shoots.occlusion[0] == pytest.approx(0.23)
    doc = json.loads((tmp_path / "ds/annotations/train.json").read_text())
    assert doc["annotations"][0]["occlusion_level"] == "light"


def test_image_found_by_windows_image_path(labelme_dir, tmp_path):
    (labelme_dir / "photos").mkdir(parents=True)
    cv2.imwrite(str(labelme_dir / "photos" / "IMG_7.jpg"), make_image(320, 240))
    write_labelme(labelme_dir / "json", "label_7", bud1(10, 10, 1), write_image=False,
                  image_path="..\\photos\\IMG_7.jpg")
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert report.problems == []
    source = manifest["sources"][0]
    assert source["image"] == "photos/IMG_7.jpg"
    assert source["image_from"] == "file"


def test_embedded_image_data_is_used_when_the_file_is_missing(labelme_dir, tmp_path):
    write_labelme(labelme_dir, "embedded", bud1(10, 10, 1), write_image=False, embed=True)
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert report.problems == []
    assert manifest["sources"][0]["image_from"] == "imageData"
    written = tmp_path / "ds" / manifest["images"][0]["file"]
    assert written.exists() and written.suffix == ".jpg"


def test_size_mismatch_is_reported_and_the_real_image_trusted(labelme_dir, tmp_path):
    write_labelme(labelme_dir, "resized", bud1(10, 10, 1), declared_size=(640, 480))
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert kinds(report.problems) == ["size_mismatch"]
    assert "320x240" in report.problems[0].problem and "640x480" in report.problems[0].problem
    assert report.problems[0].action == "kept"
    doc = json.loads((tmp_path / "ds/annotations/train.json").read_text())
    assert (doc["images"][0]["width"], doc["images"][0]["height"]) == (320, 240)


def test_crop_with_embedded_full_size_data_picks_the_matching_image(labelme_dir, tmp_path):
    # A crop tool wrote crop.jpg (200x150) next to the JSON, but the JSON still declares the
    # full photo's size and embeds the full photo: imageData matches and wins.
    full = make_image(320, 240, seed=3)
    write_labelme(labelme_dir, "crop", bud1(10, 10, 1), image=full, embed=True,
                  write_image=False, image_path="..\\IMG_full.jpg")
    cv2.imwrite(str(labelme_dir / "crop.jpg"), make_image(200, 150, seed=4))
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert kinds(report.problems) == ["size_mismatch"]
    assert "imageData matches and is used" in report.problems[0].problem
    assert manifest["sources"][0]["image_from"] == "imageData"
    doc = json.loads((tmp_path / "ds/annotations/train.json").read_text())
    assert (doc["images"][0]["width"], doc["images"][0]["height"]) == (320, 240)


def test_points_without_boxes_are_reported_not_guessed(labelme_dir, tmp_path):
    shapes = [point("Bud_top", 50, 15), point("First leaf_top", 80, 40),
              point("First leaf_bottom", 50, 60), point("Picking point", 50, 140)]
    write_labelme(labelme_dir, "crop", shapes)
    report, _ = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert kinds(report.problems) == ["no_usable_shoot"] + ["points_without_box"] * 4
    assert not report.written and not (tmp_path / "ds").exists()
    assert "--box-from keypoints" in report.empty_reason


def test_cli_exits_non_zero_and_says_why_when_no_shoot_is_kept(labelme_dir, tmp_path, capsys):
    write_labelme(labelme_dir, "crop", [point("Bud_top", 50, 15), point("Picking point", 50, 90)])
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 1
    captured = capsys.readouterr()
    assert "no shoot was kept" in captured.err and "--box-from keypoints" in captured.err
    assert "nothing written" in captured.out and not (tmp_path / "ds").exists()


def test_unknown_labels_alone_suggest_a_label_map(labelme_dir, tmp_path, capsys):
    write_labelme(labelme_dir, "a", [rectangle("bud-one", 10, 10, 60, 90)])
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 1
    err = capsys.readouterr().err
    assert "'bud-one'" in err and "--map FROM=TO" in err


def test_an_empty_folder_is_an_error_that_names_it(labelme_dir, tmp_path, capsys):
    labelme_dir.mkdir()
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 1
    assert f"{labelme_dir} holds no Labelme JSON file" in capsys.readouterr().err


def test_box_from_keypoints_makes_the_box_with_margin(labelme_dir, tmp_path):
    shapes = [point("Bud_top", 50, 20), point("First leaf_top", 90, 40),
              point("First leaf_bottom", 50, 60), point("Picking point", 50, 120)]
    write_labelme(labelme_dir, "crop", shapes)
    report, _ = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0,
                        box_from="keypoints", box_margin=0.1, default_class="Bud1")
    assert report.problems == []
    shoots = all_shoots(tmp_path / "ds")["crop"]
    assert list(shoots.classes) == [0]
    assert shoots.boxes[0] == pytest.approx([50 - 4, 20 - 10, 90 + 4, 120 + 10])


def test_box_from_keypoints_auto_class_sees_second_leaf(labelme_dir, tmp_path):
    shapes = [point("Bud_top", 50, 20), point("Second leaf_top", 20, 70),
              point("Picking point", 50, 120)]
    write_labelme(labelme_dir, "crop", shapes)
    convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0, box_from="keypoints")
    assert list(all_shoots(tmp_path / "ds")["crop"].classes) == [1]


def test_every_failure_is_reported_and_valid_shapes_are_kept(labelme_dir, tmp_path):
    shapes = (
        bud1(10, 10, 1)
        + [point("Second leaf_top", 15, 50, 1)]  # not owned by a Bud1
        + [point("Bud_top", 22, 8, 1)]  # duplicate in shoot 1
        + [point("Stem", 30, 30, 1)]  # unknown label
        + [{"label": "Bud2", "points": [[200, 10], [260, 10], [230, 90]], "group_id": 3,
            "description": "", "shape_type": "polygon", "flags": {}, "mask": None}]
        + [point("Bud_top", 300, 230)]  # in no box
        + bud2(120, 20, 2)
    )
    write_labelme(labelme_dir, "messy", shapes)
    (labelme_dir / "broken.json").write_text("{not json")
    write_labelme(labelme_dir, "noimage", bud1(10, 10, 1), write_image=False)
    report, manifest = convert(labelme_dir, tmp_path / "ds", test_count=0, val_ratio=0)
    assert kinds(report.problems) == sorted([
        "keypoint_not_owned", "duplicate_keypoint", "unknown_label", "non_rectangle_box",
        "point_outside_boxes", "unreadable_json", "missing_image"])
    by_kind = {p.kind: p for p in report.problems}
    assert by_kind["unknown_label"].file == "messy.json"
    assert "'Stem'" in by_kind["unknown_label"].problem
    assert "shape #" in by_kind["unknown_label"].shape
    assert by_kind["non_rectangle_box"].shape.startswith("shape #")
    assert "polygon" in by_kind["non_rectangle_box"].problem
    assert by_kind["unreadable_json"].file == "broken.json"
    assert by_kind["missing_image"].file == "noimage.json"
    # The valid shoots of the messy file survive whole.
    shoots = all_shoots(tmp_path / "ds")["messy"]
    assert list(shoots.classes) == [0, 1]
    assert shoots.keypoints[0, schema.KEYPOINT_INDEX["bud_top"], :2] == pytest.approx([30, 15])
    assert (shoots.keypoints[0, [2, 4]] == 0).all()
    assert (shoots.keypoints[1, :, 2] == schema.VISIBLE).all()
    assert len(manifest["problems"]) == 7
    assert {row["kind"] for row in manifest["problem_summary"]} == set(by_kind)


def test_cli_prints_the_problem_table(labelme_dir, tmp_path, capsys):
    write_labelme(labelme_dir, "a", bud1(10, 10, 1) + [point("Stem", 30, 30, 1)])
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert "unknown_label" in out and "a.json" in out and "'Stem'" in out


def test_strict_exits_non_zero_and_writes_nothing(labelme_dir, tmp_path, capsys):
    write_labelme(labelme_dir, "a", bud1(10, 10, 1) + [point("Stem", 30, 30, 1)])
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds"), "--strict"]) == 2
    assert not (tmp_path / "ds").exists()
    assert "nothing written" in capsys.readouterr().out


def test_existing_destination_needs_overwrite(labelme_dir, tmp_path, capsys):
    write_labelme(labelme_dir, "a", bud1(10, 10, 1))
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 0
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds")]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["convert", str(labelme_dir), str(tmp_path / "ds"), "--overwrite"]) == 0


def test_depth_maps_beside_images_are_copied_into_depth_split(labelme_dir, tmp_path):
    write_labelme(labelme_dir, "photo", bud1(10, 10, 1))
    write_labelme(labelme_dir / "day1", "IMG_1", bud2(10, 10, 1))
    write_labelme(labelme_dir, "plain", bud1(10, 10, 1))  # no depth map: nothing to say
    write_labelme(labelme_dir, "embedded", bud1(10, 10, 1), write_image=False, embed=True)
    depth = np.arange(240 * 320, dtype=np.uint16).reshape(240, 320)
    cv2.imwrite(str(labelme_dir / "photo_depth.png"), depth)
    cv2.imwrite(str(labelme_dir / "day1" / "IMG_1_depth.png"), depth[::-1])
    np.save(labelme_dir / "embedded_depth.npy", depth.astype(np.float32))
    (labelme_dir / "camera.json").write_text('{"fx": 300, "fy": 300, "cx": 160, "cy": 120}')
    dst = tmp_path / "ds"
    report, manifest = convert(labelme_dir, dst, test_count=0, val_ratio=0)
    assert report.problems == []
    copies = {"depth/train/photo_depth.png": labelme_dir / "photo_depth.png",
              "depth/train/day1__IMG_1_depth.png": labelme_dir / "day1" / "IMG_1_depth.png",
              "depth/train/embedded_depth.npy": labelme_dir / "embedded_depth.npy"}
    assert sorted(p.name for p in (dst / "depth" / "train").iterdir()) == sorted(
        Path(rel).name for rel in copies)
    for rel, source in copies.items():
        assert (dst / rel).read_bytes() == source.read_bytes()
    entries = {e["file"]: e for e in manifest["depth_maps"]}
    assert set(entries) == set(copies)
    assert entries["depth/train/day1__IMG_1_depth.png"]["source"] == "day1/IMG_1_depth.png"
    assert entries["depth/train/photo_depth.png"]["image"] == "images/train/photo.jpg"
    assert entries["depth/train/photo_depth.png"]["sha256"] == hashlib.sha256(
        (labelme_dir / "photo_depth.png").read_bytes()).hexdigest()
    assert (dst / "camera.json").is_file()

    for source in copies.values():
        source.unlink()
    _, manifest = convert(labelme_dir, dst, test_count=0, val_ratio=0, overwrite=True)
    assert manifest["depth_maps"] == [] and not (dst / "depth").exists()


def _many_photos(folder: Path, n: int) -> None:
    for i in range(n):
        write_labelme(folder, f"photo_{i:03d}", bud1(10, 10, 1), width=64, height=96, seed=i)


def test_split_follows_the_paper_and_is_reproducible(labelme_dir, tmp_path):
    _many_photos(labelme_dir, 40)
    _, first = convert(labelme_dir, tmp_path / "a", test_count=5, val_ratio=0.1, seed=3)
    _, again = convert(labelme_dir, tmp_path / "b", test_count=5, val_ratio=0.1, seed=3)
    _, other = convert(labelme_dir, tmp_path / "c", test_count=5, val_ratio=0.1, seed=4)
    splits = {s["json"]: s["split"] for s in first["sources"]}
    assert splits == {s["json"]: s["split"] for s in again["sources"]}
    assert splits != {s["json"]: s["split"] for s in other["sources"]}
    counts = first["counts"]["images"]
    assert counts == {"train": 31, "val": 4, "test": 5}


def test_split_is_leak_free_for_crops_of_one_photo(labelme_dir, tmp_path):
    _many_photos(labelme_dir, 12)
    for photo in range(3):
        for crop in range(4):
            write_labelme(labelme_dir / "crops", f"P{photo}_crop{crop}", bud1(5, 5, 1),
                          width=64, height=96, seed=100 + 4 * photo + crop,
                          image_path=f"..\\\\fullsize\\\\P{photo}.jpg")
    _, manifest = convert(labelme_dir, tmp_path / "ds", test_ratio=0.25, val_ratio=0.2, seed=1)
    crop_splits = {}
    for source in manifest["sources"]:
        if source["json"].startswith("crops/"):
            photo = Path(source["json"]).stem.split("_")[0]
            crop_splits.setdefault(photo, set()).add(source["split"])
    assert all(len(s) == 1 for s in crop_splits.values())
    hashes: dict[str, str] = {}
    for image in manifest["images"]:
        assert hashes.setdefault(image["sha256"], image["split"]) == image["split"]
        assert (tmp_path / "ds" / image["file"]).exists()


def test_duplicate_photos_share_a_split(labelme_dir, tmp_path):
    _many_photos(labelme_dir, 20)
    (labelme_dir / "copy").mkdir()
    for i in range(20):
        for suffix in (".json", ".jpg"):
            src = labelme_dir / f"photo_{i:03d}{suffix}"
            (labelme_dir / "copy" / src.name).write_bytes(src.read_bytes())
    _, manifest = convert(labelme_dir, tmp_path / "ds", test_ratio=0.3, seed=2)
    by_hash: dict[str, set] = {}
    for source in manifest["sources"]:
        by_hash.setdefault(source["image_sha256"], set()).add(source["split"])
    assert all(len(s) == 1 for s in by_hash.values())
    assert len({s["output"] for s in manifest["sources"]}) == 40


def test_group_pattern_keeps_named_families_together(labelme_dir, tmp_path):
    for plant in range(6):
        for view in range(3):
            write_labelme(labelme_dir, f"plant{plant}_view{view}", bud1(5, 5, 1), width=64,
                          height=96, seed=10 * plant + view)
    _, manifest = convert(labelme_dir, tmp_path / "ds", test_count=3, seed=0,
                          group_pattern=r"(plant\d+)_")
    families: dict[str, set] = {}
    for source in manifest["sources"]:
        families.setdefault(source["json"].split("_")[0], set()).add(source["split"])
    assert all(len(s) == 1 for s in families.values())
    assert manifest["counts"]["images"]["test"] == 3
