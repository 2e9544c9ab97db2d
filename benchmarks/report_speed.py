"""How long ``yolopc report`` takes: two models on 100 test images, on this machine.

Makes (or reuses) a synthetic dataset of ``--images`` test scenes in ``--work``, and two
``yolo-pc-n`` checkpoints unless ``--weights`` gives them (untrained ones detect little, so a
trained pair is the fairer test: ``--weights A B``), then runs ``yolopc report`` on the test
split ``--repeat`` times and times each whole command (model loading, prediction, scoring,
figures, gallery, page). The target: under 2 minutes on 2 CPU cores.

    python benchmarks/report_speed.py --weights runs/a/weights/best.pt runs/b/weights/best.pt
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

from helpers import RESULTS, WORK, cpu_name
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.synth import synthesize
from yolopc.models.checkpoint import checkpoint_dict, save_checkpoint
from yolopc.models.yolo_pose import YOLOPose, preset

TARGET_S = 120.0


def dataset(folder: Path, images: int) -> Path:
    yaml_path = folder / "dataset" / "dataset.yaml"
    if not yaml_path.exists():
        synthesize(folder / "labelme", images, seed=5)
        convert_labelme(folder / "labelme", folder / "dataset",
                        ConvertOptions(test_count=images, val_ratio=0.0, seed=5),
                        progress=False)
    return yaml_path




def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", nargs="*", default=[])
    parser.add_argument("--images", type=int, default=100)
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--work", type=Path, default=WORK / "report_speed")
    parser.add_argument("--out", type=Path, default=RESULTS / "report_speed.json")
    args = parser.parse_args()

    data = dataset(args.work, args.images)
    weights = list(args.weights)
    for seed in range(len(weights), 2):
        torch.manual_seed(seed)
        path = args.work / f"untrained{seed}.pt"
        save_checkpoint(path, checkpoint_dict(YOLOPose(preset("yolo-pc-n")), imgsz=args.imgsz))
        weights.append(str(path))
    seconds = []
    for attempt in range(args.repeat):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "yolopc.cli", "report", "--weights", *weights,
                        "--data", str(data), "--split", "test", "--imgsz", str(args.imgsz),
                        "--threads", str(args.threads),
                        "--out", str(args.work / f"report{attempt}")],
                       check=True, capture_output=True)
        seconds.append(time.perf_counter() - started)
    result = {"images": args.images, "models": weights, "imgsz": args.imgsz,
              "threads": args.threads, "cpu": cpu_name(), "seconds": seconds,
              "best_s": min(seconds), "target_s": TARGET_S, "meets": min(seconds) < TARGET_S}
    print(f"{'run':>4} {'seconds':>8}")
    for attempt, value in enumerate(seconds):
        print(f"{attempt:>4} {value:>8.1f}")
    print(f"best {min(seconds):.1f} s for {len(weights)} models on {args.images} images "
          f"(target under {TARGET_S:.0f} s) on {result['cpu']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
