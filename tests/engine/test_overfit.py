"""Learning, for real: a small model overfits a handful of synthetic images, and the project's
own metrics say so."""

from __future__ import annotations

from pathlib import Path

import torch

from yolopc import YOLOPC
from yolopc.config import TrainConfig
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.synth import synthesize
from yolopc.engine.evaluate import evaluate
from yolopc.engine.fit import fit

# 100 epochs of 2 steps (about 2.5 minutes on 2 cores). No augmentation: the point is to fit.
# The L1 keypoint term gives the keypoints a signal where the wide OKS loss has flattened.
# Every setting is spelled out (box_weight as when the seeds below were measured), so a change
# of the training defaults does not move this test's margins unmeasured.
SETTINGS = dict(model="yolo-pc-n", imgsz=256, batch=4, nbs=4, workers=0, epochs=100,
                optimizer="AdamW", lr0=0.003, lrf=0.05, schedule="linear", warmup_epochs=0,
                ema=False, kpt_l1_weight=1.0, box_weight=0.05, val=False, mosaic=0.0,
                close_mosaic=0, translate=0.0, scale=0.0, fliplr=0.0, hsv_h=0.0, hsv_s=0.0,
                hsv_v=0.0, seed=0)


def test_yolo_pc_n_overfits_eight_synthetic_images(tmp_path: Path):
    """Training seeds 0, 1, 2 of these settings reached box AP50 0.905 / 0.915 / 0.817, pose
    AP50 0.905 / 0.923 / 0.817, APK 97.5 / 97.4 / 95.5 and NME 0.018 / 0.017 / 0.022 on a
    2-core AMD EPYC (AVX2) CPU with the nano's keypoint refiner (R38; without it: box AP50
    0.753 / 0.731 / 0.866, APK 96.2 / 97.6 / 97.7, NME 0.024 / 0.018 / 0.019; towers of two:
    0.773 / 0.979 / 0.911; 5 x 5 cheap kernels: 0.917 / 0.816 / 1.000; the ReOrg stem and two
    snakes, on an Intel CPU with AVX-512: 0.835 / 0.848 / 1.000). The bars sit at least 0.13
    below the worst seed (APK 20 points, NME 0.048 above it), so another CPU's rounding, which
    changes the trajectory as another seed does, still clears them."""
    synthesize(tmp_path / "labelme", 8, seed=1, size=(256, 192), difficulty="easy")
    convert_labelme(tmp_path / "labelme", tmp_path / "ds",
                    ConvertOptions(test_count=0, val_ratio=0.0), progress=False)
    run = fit(TrainConfig(data=str(tmp_path / "ds"), project=str(tmp_path), name="overfit",
                          **SETTINGS), progress=False)
    model = YOLOPC.load(run / "weights" / "last.pt").model
    images = TeaShootDataset(tmp_path / "ds", "train", 256)
    metrics = evaluate(model, build_dataloader(images, 8), torch.device("cpu"), progress=False)
    assert metrics["box_AP50"] >= 0.6, metrics
    assert metrics["pose_AP50"] >= 0.6, metrics
    assert metrics["APK"] >= 75, metrics
    assert metrics["NME"] < 0.07, metrics
