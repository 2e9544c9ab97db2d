"""Hostile and careless input at every entry point: predict, serve, convert, the training loader,
val, train and export. Each case asserts a clear message naming the input, the exit status, no
Python traceback, nothing written outside the destination, and, where a size limit applies, the
peak memory of a subprocess."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from hostile_files import (
    deep_json,
    files_under,
    forged_jpeg,
    labelme_record,
    rle8_bmp,
    write_labelme_pair,
)
from yolopc import YOLOPC
from yolopc.cli import main
from yolopc.data.dataset import TeaShootDataset
from yolopc.data.imageio import MAX_PIXELS, ImageTooLargeError, read_depth_map, read_image
from yolopc.metrics import metrics_for_json
from yolopc.models.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint

BOMBS = {"rle8.bmp": rle8_bmp, "forged.jpg": forged_jpeg}


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    """An untrained yolo-pc-n checkpoint at 128 px."""
    model = YOLOPC.from_preset("yolo-pc-n")
    model.imgsz = 128
    return model.save(tmp_path_factory.mktemp("hostile") / "m.pt")


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``yolopc ARGV``; argparse's exit counts as a status."""
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "Traceback" not in out.out
    return code, out.out, out.err


# --- image decoding: sizes checked before any pixel is decoded ---------------------------


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_decompression_bomb_is_refused_from_its_header(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(BOMBS[name]())
    assert path.stat().st_size < 2000
    with pytest.raises(ImageTooLargeError, match=f"{name}.*20000x20000.*over the limit"):
        read_image(path)


def test_a_depth_map_bomb_is_refused_png_and_npy(tmp_path):
    png = tmp_path / "d_depth.png"
    ok, encoded = cv2.imencode(".png", np.zeros((8, 8), np.uint16))
    data = bytearray(encoded.tobytes())
    data[16:24] = (20000).to_bytes(4, "big") * 2  # IHDR width, height
    png.write_bytes(bytes(data))
    with pytest.raises(ImageTooLargeError, match="d_depth.png"):
        read_depth_map(png)
    npy = tmp_path / "d_depth.npy"
    with npy.open("wb") as f:  # a header declaring 20000 x 20000 float64, then 64 bytes
        header = "{'descr': '<f8', 'fortran_order': False, 'shape': (20000, 20000), }"
        header = header.ljust(117) + "\n"
        f.write(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode())
        f.write(bytes(64))
    with pytest.raises(ValueError, match="d_depth.npy"):
        read_depth_map(npy)


def test_an_image_within_the_limit_still_reads_in_every_format(tmp_path):
    image = np.random.default_rng(0).integers(0, 255, (30, 40, 3), dtype=np.uint8)
    for suffix in (".png", ".jpg", ".bmp", ".tif", ".webp"):
        path = tmp_path / f"ok{suffix}"
        cv2.imwrite(str(path), image)
        assert read_image(path).shape == (30, 40, 3), suffix


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_predict_names_a_bomb_exits_1_and_predicts_the_rest(tmp_path, weights, capsys, name):
    (tmp_path / name).write_bytes(BOMBS[name]())
    cv2.imwrite(str(tmp_path / "good.jpg"), np.full((48, 64, 3), 90, np.uint8))
    code, out, err = run_cli(["predict", str(tmp_path), "--weights", str(weights), "--quiet"],
                             capsys)
    assert code == 1
    assert "1 images" in out
    assert name in err and "over the limit" in err


PEAK_SCRIPT = textwrap.dedent("""
    import resource, sys
    from yolopc.cli import main
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    code = main(sys.argv[1:])
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print("EXTRA_KB", after - before, "CODE", code)
""")


def extra_memory_mb(argv: list[str]) -> tuple[float, int, str]:
    """(peak memory above the imported CLI's, MB; exit status; stderr) of ``yolopc ARGV`` in a
    fresh subprocess."""
    done = subprocess.run([sys.executable, "-c", PEAK_SCRIPT, *argv], capture_output=True,
                          text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    line = next(x for x in done.stdout.splitlines() if x.startswith("EXTRA_KB"))
    words = line.split()
    assert "Traceback" not in done.stderr, done.stderr
    return int(words[1]) / 1024, int(words[3]), done.stderr


def test_small_bombs_take_no_memory_in_predict_and_convert(tmp_path, weights):
    images = tmp_path / "images"
    images.mkdir()
    (images / "rle8.bmp").write_bytes(rle8_bmp())
    extra, code, err = extra_memory_mb(["predict", str(images), "--weights", str(weights),
                                        "--quiet"])
    assert code == 1 and "rle8.bmp" in err
    assert extra < 1024, f"{extra:.0f} MB for a 1 KB file"

    src = tmp_path / "labelme"
    write_labelme_pair(src, "good")
    (src / "bomb.json").write_text(json.dumps(labelme_record("missing.png", rle8_bmp())))
    extra, code, err = extra_memory_mb(["convert", str(src), str(tmp_path / "ds"),
                                        "--test-count", "0", "--val-ratio", "0"])
    assert code == 0
    assert extra < 1024, f"{extra:.0f} MB for a 1 KB imageData"
    written = {p.name for p in (tmp_path / "ds" / "images" / "train").iterdir()}
    assert written == {"good.jpg"}


# --- convert: one bad file is one reported problem, the rest converts --------------------


def test_convert_reports_a_bomb_in_image_data_and_writes_nothing_huge(tmp_path, capsys):
    src, dst = tmp_path / "src", tmp_path / "dst"
    write_labelme_pair(src, "good")
    (src / "bomb.json").write_text(json.dumps(labelme_record("missing.png", rle8_bmp())))
    code, out, _ = run_cli(["convert", str(src), str(dst), "--test-count", "0",
                            "--val-ratio", "0"], capsys)
    assert code == 0
    assert "bomb.json" in out and "over the limit" in out
    report = json.loads((dst / "manifest.json").read_text())
    assert report["counts"]["images"]["train"] == 1


def test_colliding_flat_names_are_all_kept_and_reported(tmp_path, capsys):
    src, dst = tmp_path / "src", tmp_path / "dst"
    for i, rel in enumerate(("a/x", "a__x", "c/d/e", "c__d__e", "c/d__e")):
        write_labelme_pair(src / Path(rel).parent, Path(rel).name, seed=i)
    code, out, _ = run_cli(["convert", str(src), str(dst), "--test-count", "0",
                            "--val-ratio", "0"], capsys)
    assert code == 0
    written = sorted(p.name for p in (dst / "images" / "train").iterdir())
    assert len(written) == 5 and len(set(written)) == 5
    coco = json.loads((dst / "annotations" / "train.json").read_text())
    names = [image["file_name"] for image in coco["images"]]
    assert sorted(names) == written
    labels = sorted(p.stem for p in (dst / "labels" / "train").iterdir())
    assert labels == sorted(Path(n).stem for n in written)
    assert "renamed_output" in out
    # the strict mode counts a renamed output as a problem and writes nothing
    code, out, _ = run_cli(["convert", str(src), str(tmp_path / "strict"), "--strict"], capsys)
    assert code != 0 and not (tmp_path / "strict").exists()


def test_symlink_loops_dangling_links_and_deep_json_are_one_problem_each(tmp_path, capsys):
    src, dst = tmp_path / "src", tmp_path / "dst"
    write_labelme_pair(src, "good")
    (src / "loop.json").symlink_to(src / "loop.json")
    (src / "dangling.json").symlink_to(src / "nowhere.json")
    (src / "deep.json").write_text(deep_json())
    before = files_under(tmp_path)
    code, out, _ = run_cli(["convert", str(src), str(dst), "--test-count", "0",
                            "--val-ratio", "0"], capsys)
    assert code == 0
    for name in ("loop.json", "dangling.json", "deep.json"):
        assert name in out, name
    assert "nested too deeply" in out
    assert json.loads((dst / "manifest.json").read_text())["counts"]["images"]["train"] == 1
    assert {p for p in files_under(tmp_path) - before if dst not in p.parents} == set()


def test_an_absolute_image_path_that_exists_is_used(tmp_path, capsys):
    photos, src = tmp_path / "photos", tmp_path / "labels"
    write_labelme_pair(photos, "far")
    src.mkdir()
    record = json.loads((photos / "far.json").read_text())
    record["imagePath"] = str(photos / "far.jpg")
    (src / "far.json").write_text(json.dumps(record))
    code, out, _ = run_cli(["convert", str(src), str(tmp_path / "ds"), "--test-count", "0",
                            "--val-ratio", "0"], capsys)
    assert code == 0, out
    assert (tmp_path / "ds" / "images" / "train" / "far.jpg").is_file()


# --- the training loader and val: corrupt images and label rows --------------------------


@pytest.fixture
def dataset(tmp_path, synthetic_dataset) -> Path:
    """A writable copy of the 5-scene synthetic dataset."""
    return Path(shutil.copytree(synthetic_dataset, tmp_path / "ds"))


@pytest.mark.parametrize("row, problem", [
    ("nan", "not finite"), ("cx 7.5", "outside the image"), ("cy -3.0", "outside the image"),
    ("w 0", "box size"), ("v 3", "visibility"),
])
def test_corrupt_label_rows_are_refused_by_file_and_line(dataset, capsys, row, problem):
    label = sorted((dataset / "labels" / "train").glob("*.txt"))[0]
    lines = label.read_text().splitlines()
    values = lines[0].split()
    column = {"nan": 1, "cx": 1, "cy": 2, "w": 3, "v": 7}[row.split()[0]]
    values[column] = "nan" if row == "nan" else row.split()[1]
    lines[0] = " ".join(values)
    label.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=f"{label.name}:1: .*{problem}"):
        TeaShootDataset(dataset, "train", 64)
    code, _, err = run_cli(["train", "--data", str(dataset), "--epochs", "1", "--imgsz", "64",
                            "--project", str(dataset.parent / "runs")], capsys)
    assert code == 2 and f"{label.name}:1" in err


def test_the_loader_and_val_name_a_bomb_among_the_images(dataset, weights, capsys):
    image = sorted((dataset / "images" / "train").iterdir())[0]
    image.write_bytes(forged_jpeg())
    samples = TeaShootDataset(dataset, "train", 64)
    with pytest.raises(ImageTooLargeError, match=image.name):
        samples[samples.images.index(image)]
    code, _, err = run_cli(["val", "--weights", str(weights), "--data", str(dataset),
                            "--split", "train", "--project", str(dataset.parent / "val")],
                           capsys)
    assert code == 2 and image.name in err and "over the limit" in err


# --- checkpoints -------------------------------------------------------------------------


def test_a_checkpoint_of_another_class_count_is_refused_at_load(tmp_path, weights, capsys):
    import torch

    checkpoint = load_checkpoint(weights)
    checkpoint["model_config"] = {**checkpoint["model_config"], "num_classes": 3}
    forged = tmp_path / "three.pt"
    torch.save(checkpoint, forged)
    with pytest.raises(CheckpointError, match="3 classes.*yolopc reads 2 classes"):
        model_from_checkpoint(load_checkpoint(forged), str(forged))
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    code, _, err = run_cli(["predict", str(tmp_path / "a.jpg"), "--weights", str(forged),
                            "--conf", "0.25", "--quiet"], capsys)
    assert code == 2 and "three.pt" in err and "3 classes" in err


def test_an_unsafe_pickle_is_refused_without_advice_to_trust_it(tmp_path):
    import pickle

    class Payload:
        def __reduce__(self):
            return (print, ("ran",))

    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps({"format": "yolopc-checkpoint", "x": Payload()}))
    with pytest.raises(CheckpointError) as error, warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        load_checkpoint(path)
    assert "evil.pt" in str(error.value) and "weights_only=False" not in str(error.value)
    assert not [w for w in shown if "pickle" in str(w.message)]  # the error says it all


# --- camera intrinsics: never an invalid JSON number -------------------------------------


@pytest.mark.parametrize("fx", [1e-300, 1e308, 0.0, float("nan")])
def test_extreme_camera_values_are_refused_with_the_file_named(tmp_path, weights, capsys, fx):
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"fx": fx, "fy": 500.0, "cx": 32.0, "cy": 24.0}))
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "a_depth.png"), np.full((48, 64), 400, np.uint16))
    code, _, err = run_cli(["predict", str(tmp_path / "a.jpg"), "--weights", str(weights),
                            "--depth", str(tmp_path), "--camera", str(camera), "--save-json",
                            "--project", str(tmp_path / "runs")], capsys)
    assert code == 2 and "camera.json" in err and "fx" in err
    assert not (tmp_path / "runs").exists()


def test_a_deeply_nested_camera_file_is_an_error_not_a_crash(tmp_path, weights, capsys):
    camera = tmp_path / "camera.json"
    camera.write_text(deep_json())
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    code, _, err = run_cli(["predict", str(tmp_path / "a.jpg"), "--weights", str(weights),
                            "--depth", str(tmp_path), "--camera", str(camera)], capsys)
    assert code == 2 and "nested too deeply" in err


# --- the service: 4xx with valid JSON for anything a client can send ---------------------


@pytest.fixture(scope="module")
def client():
    from fastapi.testclient import TestClient

    from square_backend import WhiteSquareBackend
    from yolopc.serve.app import create_app

    return TestClient(create_app(WhiteSquareBackend(128)))


def _upload(client, fields: dict | None = None, query: str = "", image: bytes | None = None):
    ok, jpeg = cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))
    ok, depth = cv2.imencode(".png", np.full((48, 64), 400, np.uint16))
    files = {"image": ("a.jpg", image if image is not None else jpeg.tobytes())}
    if fields:
        files["depth"] = ("d.png", depth.tobytes())
    return client.post(f"/v1/predict{query}", files=files, data=fields or {})


@pytest.mark.parametrize("case, fields, query, image, status", [
    ("BMP bomb", None, "", rle8_bmp(), 413),
    ("forged JPEG", None, "", forged_jpeg(), 413),
    ("fx 1e-300", {"fx": "1e-300", "fy": "500", "cx": "32", "cy": "24"}, "", None, 400),
    ("fx 1e308", {"fx": "1e308", "fy": "500", "cx": "32", "cy": "24"}, "", None, 400),
    ("cx 1e300", {"fx": "500", "fy": "500", "cx": "1e300", "cy": "24"}, "", None, 400),
    ("camera nested", {"camera": deep_json()}, "", None, 400),
    ("iou is no parameter", None, "?iou=0.5", None, 422),
    ("imgsz is no parameter", None, "?imgsz=640", None, 422),
    ("conf nan", None, "?conf=nan", None, 422),
])
def test_the_service_answers_4xx_json(client, case, fields, query, image, status):
    response = _upload(client, fields, query, image)
    assert response.status_code == status, (case, response.text)
    assert response.json()["detail"]


def test_the_service_still_answers_a_good_request(client):
    response = _upload(client, {"fx": "500", "fy": "500", "cx": "32", "cy": "24"})
    assert response.status_code == 200, response.text
    json.loads(response.text)  # strict JSON: no Infinity or NaN tokens


# --- command-line arguments --------------------------------------------------------------


@pytest.mark.parametrize("args", [
    ["--epochs", "0"], ["--epochs", "-1"], ["--imgsz", "0"], ["--imgsz", "100"],
    ["--batch", "0"], ["--batch", "-2"], ["workers=-5"], ["lr0=0"], ["mosaic=1.5"],
])
def test_untrainable_settings_are_refused_before_anything_is_written(dataset, capsys, args):
    runs = dataset.parent / "runs"
    code, out, err = run_cli(["train", "--data", str(dataset), "--project", str(runs), *args],
                             capsys)
    assert code == 2 and "error" in err
    assert "weights/best.pt" not in out and not runs.exists()


@pytest.mark.parametrize("args", [
    ["--conf", "-1"], ["--conf", "5"], ["--iou", "2"], ["--batch", "0"], ["--kpt-conf", "nan"],
    ["--max-det", "-1"], ["--max-det", "0"], ["--imgsz", "100"], ["--fuse-keypoints", "2"],
    ["--threads", "0"],
])
def test_predict_refuses_out_of_range_options(tmp_path, weights, capsys, args):
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    code, _, err = run_cli(["predict", str(tmp_path / "a.jpg"), "--weights", str(weights),
                            *args], capsys)
    assert code == 2 and args[0] in err


def test_predict_project_naming_a_file_is_a_clear_error(tmp_path, weights, capsys):
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "taken").write_text("a file")
    code, _, err = run_cli(["predict", str(tmp_path / "a.jpg"), "--weights", str(weights),
                            "--save-json", "--project", str(tmp_path / "taken"), "--quiet"],
                           capsys)
    assert code == 2 and "taken" in err


def test_export_checks_opset_and_int8_data_before_writing(tmp_path, weights, capsys):
    out = tmp_path / "m.onnx"
    code, _, err = run_cli(["export", "--weights", str(weights), "--opset", "5",
                            "--out", str(out)], capsys)
    assert code == 2 and "opset 5" in err and not out.exists()
    code, _, err = run_cli(["export", "--weights", str(weights), "--int8", "--data",
                            str(tmp_path / "nonexistent"), "--out", str(out)], capsys)
    assert code == 2 and "nonexistent" in err and not out.exists()


def test_a_truncated_video_is_reported(tmp_path, weights, capsys):
    video = tmp_path / "row.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(12):
        writer.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    writer.release()
    data = video.read_bytes()
    video.write_bytes(data[: len(data) * 6 // 10])
    code, _, err = run_cli(["predict", str(video), "--weights", str(weights), "--quiet"],
                           capsys)
    assert code == 1 and "row.avi" in err and "of the 12 frames" in err


def test_ctrl_c_during_training_says_how_to_resume(dataset, capsys, monkeypatch):
    import yolopc.engine.fit as fit_module

    real, calls = fit_module.train_one_epoch, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(fit_module, "train_one_epoch", interrupted)
    runs = dataset.parent / "runs"
    code, out, err = run_cli(["train", "--data", str(dataset), "--epochs", "3", "--imgsz", "64",
                              "--batch", "4", "--project", str(runs), "precise_bn=0",
                              "autoanchor=false"], capsys)
    assert code == 130 and "interrupted" in err
    last = runs / "exp" / "weights" / "last.pt"
    assert last.is_file() and f"--resume {last}" in out


# --- metrics.json ------------------------------------------------------------------------


def test_metrics_json_writes_null_where_nothing_was_judged():
    metrics = {"NME": 0.2, "count": -1, "nme_per_keypoint": {"bud_top": 0.1, "leaf2_top": -1.0},
               "ratio": float("inf"), "rows": [{"AP": -1.0}]}
    assert metrics_for_json(metrics) == {"NME": 0.2, "count": -1,
                                         "nme_per_keypoint": {"bud_top": 0.1, "leaf2_top": None},
                                         "ratio": None, "rows": [{"AP": None}]}
    assert MAX_PIXELS >= 8000 * 6000  # a large photo still fits


def test_a_source_inside_its_destination_is_refused_and_kept(tmp_path, capsys):
    dst = tmp_path / "ds"
    write_labelme_pair(dst / "labelme", "a")
    before = files_under(tmp_path)
    code, _, err = run_cli(["convert", str(dst / "labelme"), str(dst), "--overwrite"], capsys)
    assert code == 2 and "inside the destination" in err
    assert files_under(tmp_path) == before


def test_a_dataset_yaml_whose_path_is_missing_names_that_path(tmp_path, capsys):
    (tmp_path / "conf").mkdir()
    yaml_path = tmp_path / "conf" / "tea.yaml"
    yaml_path.write_text("path: /no/such/tea\ntrain: images/train\nkpt_shape: [6, 3]\n"
                         "names: {0: Bud1, 1: Bud2}\n")
    code, _, err = run_cli(["train", "--data", str(yaml_path), "--epochs", "1", "--imgsz", "64",
                            "--project", str(tmp_path / "runs")], capsys)
    assert code == 2 and "/no/such/tea" in err
