"""One checkpoint's test metrics under each post-processing, without retraining.

NMS within each grade (YOLOv7) or across grades (the default), keypoint fusion at a few IoUs,
test-time flip: each row runs the fused network on the split as ``yolopc val --dtype fp32``
does (twice with the flip, as ``--tta``), post-processes and scores with ``yolopc.metrics``
(with the split's depth maps when there are any), so the rows differ only in the
post-processing. Also prints, per row, the shoots reported as both
grades and the precision and recall at the best F1.

    python benchmarks/postprocess.py --weights runs/train/exp/weights/best.pt \\
        --data datasets/tea/dataset.yaml [--split test] [--depth DIR] [--rows 0 1 3]

Prints a table and writes ``--out`` (default ``docs/results/postprocess.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from helpers import RESULTS
from yolopc.api import YOLOPC
from yolopc.data.dataset import TeaShootDataset, build_dataloader
from yolopc.data.depth_maps import read_camera
from yolopc.engine.evaluate import DepthMaps, evaluate_backend, split_depth_maps
from yolopc.inference.predictor import TorchBackend
from yolopc.inference.tta import FlipAugmented

ROWS = [  # label, NMS across grades, fuse_keypoints IoU, test-time flip
    ("NMS within each grade", False, 0.0, False),
    ("NMS across grades", True, 0.0, False),
    ("across grades, fuse 0.5", True, 0.5, False),
    ("across grades, fuse 0.65", True, 0.65, False),
    ("across grades, fuse 0.8", True, 0.8, False),
    ("across grades, flip", True, 0.0, True),
    ("across grades, flip, fuse 0.65", True, 0.65, True),
]
KEYS = ("box_AP50", "box_AP50_95", "pose_AP50", "APK", "NME")


def cells(label: str, metrics: dict[str, Any]) -> list[str]:
    per_class = metrics["per_class"]
    confusion = metrics["grade_confusion"]
    mm = metrics["picking_point_mm"]
    return [label, *(f"{metrics[k]:.1f}" if k == "APK" else f"{metrics[k]:.3f}" for k in KEYS),
            "/".join(f"{per_class[c]['box_AP50']:.3f}" for c in per_class),
            f"{metrics['picking_point_px']['median']:.1f}",
            "-" if mm["count"] == 0 else f"{mm['median']:.0f}",
            f"{metrics['kpt_spread_ratio']:.2f}", f"{metrics['kpt_layout_r2']:.2f}",
            str(confusion["double_graded"]), f"{metrics['box_P']:.3f}/{metrics['box_R']:.3f}"]


HEAD = ["post-processing", *KEYS, "box AP50 per class", "pick px", "pick mm", "spread", "R^2",
        "double", "P/R"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--imgsz", type=int, help="default: the checkpoint's")
    parser.add_argument("--depth", type=Path,
                        help="folder of depth maps with camera.json (default: the dataset's)")
    parser.add_argument("--rows", type=int, nargs="+", help=f"indices into the {len(ROWS)} rows")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "postprocess.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = YOLOPC.load(args.weights)
    imgsz = args.imgsz or model.imgsz
    dataset = TeaShootDataset(args.data, args.split, imgsz)
    depth = (DepthMaps(args.depth, read_camera(args.depth / "camera.json")) if args.depth
             else split_depth_maps(dataset.info, args.split))
    loader = build_dataloader(dataset, 16, workers=0)
    network = TorchBackend(model.model, imgsz)  # what yolopc val --dtype fp32 / --tta runs
    chosen = [ROWS[i] for i in args.rows] if args.rows else ROWS
    found, table = {}, []
    for label, agnostic, fuse, flip in chosen:
        backend = FlipAugmented(network) if flip else network
        found[label] = evaluate_backend(backend, loader, sigmas=dataset.info.eval_oks_sigmas,
                                        progress=False, depth=depth, agnostic=agnostic,
                                        fuse_keypoints=fuse)
        table.append(cells(label, found[label]))
        print("  ".join(table[-1]), flush=True)
    widths = [max(len(r[i]) for r in [HEAD, *table]) for i in range(len(HEAD))]
    print("\n" + "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                     for i, (c, w) in enumerate(zip(r, widths)))
                           for r in [HEAD, *table]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"weights": str(args.weights), "data": str(args.data),
                                    "split": args.split, "rows": found}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
