"""The training loop: run folders, checkpoints, resume after SIGKILL, NaN guard, torchrun."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from yolopc import YOLOPC
from yolopc.cli import main
from yolopc.config import TrainConfig
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.synth import synthesize
from yolopc.engine.fit import epochs_within, fit, loss_sigmas
from yolopc.engine.run_log import PLOT_EVERY_S, metric_columns, plot_due, write_results
from yolopc.models.checkpoint import load_checkpoint, save_checkpoint

QUICK = dict(model="ghost-n", imgsz=64, batch=2, workers=0, epochs=2, warmup_epochs=0,
             mosaic=0.0, autoanchor=True, seed=3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fit")
    synthesize(root / "labelme", 6, seed=5, size=(128, 96), difficulty="easy")
    convert_labelme(root / "labelme", root / "ds",
                    ConvertOptions(test_count=0, val_ratio=0.34, seed=0), progress=False)
    return root / "ds"


def _config(dataset: Path, project: Path, name: str, **changes) -> TrainConfig:
    return TrainConfig(data=str(dataset), project=str(project), name=name, **{**QUICK, **changes})


def test_a_run_writes_weights_results_and_config(dataset, tmp_path):
    run = fit(_config(dataset, tmp_path, "run"), progress=False)
    assert run == tmp_path / "run"
    for name in ("weights/last.pt", "weights/best.pt", "results.csv", "results.png",
                 "config.yaml"):
        assert (run / name).is_file(), name
    rows = (run / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and "box_AP50" in rows[0] and "train/kpt" in rows[0]
    assert yaml.safe_load((run / "config.yaml").read_text())["model"] == "ghost-n"
    checkpoint = load_checkpoint(run / "weights" / "last.pt")
    assert checkpoint["epoch"] == 1 and "pose_AP50" in checkpoint["metrics"]
    assert checkpoint["train_args"]["epochs"] == 2
    assert not list((run / "weights").glob("*.tmp"))
    again = fit(_config(dataset, tmp_path, "run", epochs=1), progress=False)
    assert again == tmp_path / "run2"


def test_time_limit_shortens_the_run_and_still_writes_best(dataset, tmp_path):
    # 6000 epochs of 2 steps would be a long run for optimizer=auto (SGD); the limit ends it
    # after one epoch, and a time-limited run counts as short (AdamW)
    run = fit(_config(dataset, tmp_path, "timed", epochs=6000, time_limit=0.0001, val=False),
              progress=False)
    rows = (run / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 2  # header + the one epoch that the limit allows
    train_args = load_checkpoint(run / "weights" / "last.pt")["train_args"]
    assert train_args["epochs"] == 1
    assert train_args["optimizer"] == "AdamW"
    best = load_checkpoint(run / "weights" / "best.pt")
    assert "train_state" not in best and best["epoch"] == 0


def test_a_resumed_time_limited_run_counts_the_minutes_already_spent(dataset, tmp_path):
    run = fit(_config(dataset, tmp_path, "timed", epochs=1, time_limit=10, val=False),
              progress=False)
    last = run / "weights" / "last.pt"
    checkpoint = load_checkpoint(last)
    assert checkpoint["train_state"]["elapsed_s"] > 0
    # as if interrupted after epoch 0 of a 5-epoch bound, with all 10 minutes spent
    checkpoint["train_state"]["epoch_bound"] = 5
    checkpoint["train_state"]["elapsed_s"] = 600.0
    save_checkpoint(last, checkpoint)
    fit(TrainConfig(resume=str(last)), progress=False)
    resumed = load_checkpoint(last)
    assert resumed["epoch"] == 1  # the one epoch it started, not the rest of the bound
    assert resumed["train_state"]["elapsed_s"] > 600.0


def test_a_resumed_time_limited_run_may_use_time_left_up_to_the_epochs_asked_for(dataset,
                                                                                   tmp_path):
    """The epoch estimate saved before an interruption is not a cap: a resumed run that finds
    time left trains on, up to the epochs asked for and never beyond them."""
    run = fit(_config(dataset, tmp_path, "timed", epochs=1, time_limit=10, val=False),
              progress=False)
    last = run / "weights" / "last.pt"
    checkpoint = load_checkpoint(last)
    assert checkpoint["train_state"]["epoch_bound"] == 1
    # as if 3 epochs were asked for and a slow first epoch estimated 1 within the 10 minutes
    checkpoint["train_state"]["epoch_bound"] = 3
    save_checkpoint(last, checkpoint)
    fit(TrainConfig(resume=str(last)), progress=False)
    resumed = load_checkpoint(last)
    assert resumed["epoch"] == 2 and resumed["train_args"]["epochs"] == 3


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["train_state"]["model"]


def test_resume_after_sigkill_continues_exactly(dataset, tmp_path):
    uninterrupted = fit(_config(dataset, tmp_path, "full", epochs=3), progress=False)
    # the child SIGKILLs itself as epoch 1 begins, right after epoch 0's checkpoint: a real
    # kill (no clean-up runs) at the same point on any machine, however fast its epochs are.
    # It computes with this process's thread count, whatever OMP_NUM_THREADS it inherits
    # (another library may have set it here): the sums, and so the weights, then agree.
    script = """
import os, signal, sys
import torch
import yolopc.engine.fit as engine
from yolopc.config import TrainConfig
torch.set_num_threads(int(sys.argv[2]))
train = engine.train_one_epoch
def train_until_epoch_1(model, criterion, loader, optimizer, device, epoch, **kwargs):
    if epoch == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return train(model, criterion, loader, optimizer, device, epoch, **kwargs)
engine.train_one_epoch = train_until_epoch_1
engine.fit(TrainConfig.load(sys.argv[1]), progress=False)
"""
    config = _config(dataset, tmp_path, "killed", epochs=3)
    config.save(tmp_path / "killed.yaml")
    process = subprocess.run([sys.executable, "-c", script, str(tmp_path / "killed.yaml"),
                              str(torch.get_num_threads())],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300)
    assert process.returncode == -signal.SIGKILL, process.stderr.decode()[-2000:]
    last = tmp_path / "killed" / "weights" / "last.pt"
    assert load_checkpoint(last)["epoch"] == 0
    resumed = fit(TrainConfig(resume=str(last)), progress=False)
    assert resumed == tmp_path / "killed"
    final = load_checkpoint(last)
    assert final["epoch"] == 2
    assert (resumed / "weights" / "best.pt").is_file()
    YOLOPC.load(resumed / "weights" / "best.pt")
    expected = _weights(uninterrupted / "weights" / "last.pt")
    for name, value in _weights(last).items():
        assert torch.allclose(value.float(), expected[name].float(), atol=1e-5), name
    rows = (resumed / "results.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2"]


def test_non_finite_loss_skips_the_step_and_says_so(dataset, tmp_path, monkeypatch, capsys):
    from yolopc.losses import criterion as criterion_module

    original = criterion_module.PoseCriterion.__call__
    calls = {"n": 0}

    def sometimes_nan(self, outputs, batch):
        calls["n"] += 1
        loss, items = original(self, outputs, batch)
        return (loss * float("nan"), items) if calls["n"] == 1 else (loss, items)

    monkeypatch.setattr(criterion_module.PoseCriterion, "__call__", sometimes_nan)
    run = fit(_config(dataset, tmp_path, "nan", epochs=1), progress=False)
    assert "step skipped" in capsys.readouterr().out
    header, row = (run / "results.csv").read_text().strip().splitlines()
    assert dict(zip(header.split(","), row.split(",")))["train/skipped_batches"] == "1.0"
    for value in _weights(run / "weights" / "last.pt").values():
        assert torch.isfinite(value.float()).all()


def test_train_and_val_from_the_command_line(dataset, tmp_path, capsys):
    project = tmp_path / "runs"
    assert main(["train", "--data", str(dataset / "dataset.yaml"), "--model", "ghost-n",
                 "--epochs", "1", "--imgsz", "64", "--batch", "2", "--workers", "0",
                 "--project", str(project), "--name", "cli", "mosaic=0", "warmup_epochs=0"]) == 0
    weights = project / "cli" / "weights" / "best.pt"
    assert weights.is_file()
    capsys.readouterr()
    assert main(["val", "--weights", str(weights), "--data", str(dataset), "--split", "val",
                 "--json", "--project", str(tmp_path / "val")]) == 0
    metrics = json.loads(capsys.readouterr().out)
    for key in ("box_AP50", "box_AP50_95", "box_P", "box_R", "pose_AP50", "pose_AP50_95",
                "APK", "NME", "per_class", "lighting", "occlusion"):
        assert key in metrics
    assert json.loads((tmp_path / "val" / "exp" / "metrics.json").read_text()) == metrics
    assert main(["train", "--data", str(dataset), "bogus=1"]) == 2
    assert "unknown training setting" in capsys.readouterr().err


def test_val_scores_a_coco_results_file(dataset, tmp_path, capsys):
    gt = dataset / "annotations" / "val.json"
    document = json.loads(gt.read_text())
    results = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                "keypoints": a["keypoints"], "score": 0.9} for a in document["annotations"]]
    (tmp_path / "results.json").write_text(json.dumps(results))
    assert main(["val", "--gt", str(gt), "--predictions", str(tmp_path / "results.json"),
                 "--json", "--project", str(tmp_path / "val")]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["box_AP50"] == pytest.approx(1.0) and metrics["pose_AP50"] == pytest.approx(1.0)
    assert metrics["NME"] == pytest.approx(0.0) and metrics["APK"] == pytest.approx(100.0)


def test_torchrun_trains_on_two_cpu_processes(dataset, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
         "--master_port", "29533", "-m", "yolopc.cli", "train", "--data", str(dataset),
         "--model", "ghost-n", "--epochs", "1", "--imgsz", "64", "--batch", "2",
         "--workers", "0", "--project", str(tmp_path), "--name", "ddp", "mosaic=0",
         "warmup_epochs=0"],
        capture_output=True, text=True, timeout=600, env=env, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ddp"]
    checkpoint = load_checkpoint(tmp_path / "ddp" / "weights" / "last.pt")
    assert checkpoint["epoch"] == 0
    assert len((tmp_path / "ddp" / "results.csv").read_text().strip().splitlines()) == 2


def test_image_size_must_be_a_multiple_of_64(dataset, tmp_path):
    with pytest.raises(ValueError, match="multiple of 64"):
        fit(_config(dataset, tmp_path, "bad", imgsz=160), progress=False)
    assert not (tmp_path / "bad").exists()


def test_results_csv_aligns_columns_by_name_whatever_the_order_of_a_row(tmp_path):
    path = tmp_path / "results.csv"
    write_results(path, {"epoch": 0, "grad/total": 9.0, "pos/P3": 7.0})
    write_results(path, {"epoch": 1, "pos/P3": 6.0, "grad/total": 5.0})  # another order
    write_results(path, {"epoch": 2, "grad/total": 4.0, "pos/P3": 5.0, "box_AP50": 0.5})
    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["grad/total"] for r in rows] == ["9.0", "5.0", "4.0"]
    assert [r["pos/P3"] for r in rows] == ["7.0", "6.0", "5.0"]
    assert [r["box_AP50"] for r in rows] == ["", "", "0.5"]


def test_results_png_is_redrawn_so_that_drawing_stays_a_small_share_of_training():
    # a cheap plot is redrawn every PLOT_EVERY_S seconds, never sooner
    assert not plot_due(PLOT_EVERY_S - 1, plot_cost_s=0.1)
    assert plot_due(PLOT_EVERY_S + 1, plot_cost_s=0.1)
    # a plot of 2.4 s (a small CPU) waits 120 s: 2% of the time, not 7% of 35 s epochs
    assert not plot_due(100.0, plot_cost_s=2.4)
    assert plot_due(121.0, plot_cost_s=2.4)


def test_a_time_limit_takes_the_epoch_count_that_ends_nearest_it():
    assert epochs_within(5, per_epoch_s=45.0) == 7  # 315 s, not 6 epochs and 270 s
    assert epochs_within(5, per_epoch_s=41.0) == 7  # 287 s
    assert epochs_within(5, per_epoch_s=55.0) == 5  # 275 s rather than 330 s
    assert epochs_within(0.01, per_epoch_s=30.0) == 1  # never none


def test_loss_sigmas_narrow_geometrically_to_the_final_one_at_the_last_epoch():
    config = TrainConfig(epochs=5, kpt_loss_sigmas=(0.2,) * 6, kpt_sigma_final=0.05)
    assert loss_sigmas(config, 0) == pytest.approx((0.2,) * 6)
    assert loss_sigmas(config, 2) == pytest.approx((0.1,) * 6)  # sqrt(0.2 * 0.05)
    assert loss_sigmas(config, 4) == pytest.approx((0.05,) * 6)
    steady = TrainConfig(epochs=5)
    assert loss_sigmas(steady, 3) == steady.kpt_loss_sigmas


def test_results_csv_columns_keep_numbers_and_mappings_of_numbers_one_level_down():
    metrics = {"box_AP50": 0.5, "nme_per_keypoint": {"bud_top": 0.125, "picking_point": 0.25},
               "picking_point_px": {"median": 3.0, "count": 4},
               "per_class": {"Bud1": {"box_AP50": 0.4}}, "grade_confusion": {"matrix": {}}}
    assert metric_columns(metrics) == {
        "box_AP50": 0.5, "nme_per_keypoint/bud_top": 0.125,
        "nme_per_keypoint/picking_point": 0.25, "picking_point_px/median": 3.0,
        "picking_point_px/count": 4.0}
