"""``yolopc report``: the paper's tables and figures for one or more models on one split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from yolopc.cli_deploy import input_size, positive


def add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="an HTML page of the paper's tables and figures for one "
                                      "or more models on one split (and its JSON twin)")
    p.add_argument("--weights", nargs="+", required=True,
                   help="checkpoints or exported .onnx models, compared side by side")
    p.add_argument("--data", required=True, help="dataset.yaml (or its folder)")
    p.add_argument("--split", default="test")
    p.add_argument("--out", type=Path, default=Path("report"), help="folder (default report/)")
    p.add_argument("--imgsz", type=input_size, help="input size (default: each model's)")
    p.add_argument("--threads", type=positive)
    p.add_argument("--cam-images", type=int, default=3,
                   help="images with Grad-CAM heatmaps (default 3; 0: none)")
    p.add_argument("--cam-level", type=int, default=0, help="output level of the heatmaps "
                   "(0: the finest, stride 8)")
    p.add_argument("--cam-keypoint", default="picking_point",
                   help="keypoint whose confidence the second heatmap follows")
    p.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    p.set_defaults(func=run_report)


def model_name(weights: str) -> str:
    """What the page calls a model: its file's stem, or its run's folder for a
    ``RUN/weights/best.pt`` (or ``last.pt``)."""
    path = Path(str(weights))
    if path.stem in ("best", "last") and path.parent.name == "weights":
        return path.parent.parent.name
    return path.stem


def run_report(args: argparse.Namespace) -> int:
    from yolopc.report.collect import collect
    from yolopc.report.page import write_report

    names = [model_name(w) for w in args.weights]
    names = [Path(str(w)).name if names.count(n) > 1 else n for n, w in zip(names, args.weights)]
    names = [f"{n} ({i + 1})" if names.count(n) > 1 else n for i, n in enumerate(names)]
    runs = [collect(w, args.data, args.split, args.imgsz, args.threads, name=n)
            for w, n in zip(args.weights, names)]
    cam = {"images": args.cam_images, "level": args.cam_level, "keypoint": args.cam_keypoint}
    page = write_report(runs, args.out, args.split, str(args.data), cam)
    if args.json:
        print(json.dumps(json.loads((args.out / "report.json").read_text())["models"]))
    print(f"report: {page}")
    return 0
