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

# 150 epochs of 2 steps (the test took 2.5 minutes on a 2-core AMD EPYC with AVX-512). No
# augmentation: the point is to fit. The L1 keypoint term gives the keypoints a signal where the
# wide OKS loss has flattened. Every setting is spelled out (box_weight is the training default),
# so a change of the training defaults does not move this test's margins unmeasured.
SETTINGS = dict(model="yolo-pc-n", imgsz=256, batch=4, nbs=4, workers=0, epochs=150,
                optimizer="AdamW", lr0=0.003, lrf=0.05, schedule="linear", warmup_epochs=0,
                ema=False, kpt_l1_weight=1.0, box_weight=0.5, val=False, mosaic=0.0,
                close_mosaic=0, translate=0.0, scale=0.0, fliplr=0.0, hsv_h=0.0, hsv_s=0.0,
                hsv_v=0.0, seed=0)


def test_yolo_pc_n_overfits_eight_synthetic_images(tmp_path: Path):
    """Seeds 0, 1, 2 of these settings reached box AP50 1.000 / 1.000 / 0.951, pose AP50 the
    same, APK 98.5 / 99.0 / 98.9 and NME 0.013 / 0.012 / 0.012 on a 2-core AMD EPYC with
    AVX-512, and box AP50 0.979 / 0.958 / 1.000 (APK 98.6-98.8, NME 0.013) with torch held to
    AVX2 kernels (``ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2``, which reproduces an AVX2
    machine's numbers). CPUs round differently, which moves the trajectory as another seed
    does: the earlier settings (100 epochs, box_weight 0.05) gave seed 0 box AP50 0.904 with
    AVX2 and 0.574 with AVX-512. The bars sit about 0.2 below the worst run (APK 13 points,
    NME 3x above it)."""
    synthesize(tmp_path / "labelme", 8, seed=1, size=(256, 192), difficulty="easy")
    convert_labelme(tmp_path / "labelme", tmp_path / "ds",
                    ConvertOptions(test_count=0, val_ratio=0.0), progress=False)
    run = fit(TrainConfig(data=str(tmp_path / "ds"), project=str(tmp_path), name="overfit",
                          **SETTINGS), progress=False)
    model = YOLOPC.load(run / "weights" / "last.pt").model
    images = TeaShootDataset(tmp_path / "ds", "train", 256)
    metrics = evaluate(model, build_dataloader(images, 8), torch.device("cpu"), progress=False)
    assert metrics["box_AP50"] >= 0.75, metrics
    assert metrics["pose_AP50"] >= 0.75, metrics
    assert metrics["APK"] >= 85, metrics
    assert metrics["NME"] < 0.04, metrics
