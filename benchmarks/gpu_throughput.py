"""End-to-end images per second of a yolopc model on a GPU: the paper's deployment figure.

The paper reports the full YOLO-PC at 30.3 images/s on an RTX 4060 (640 px). This check runs
one model through :class:`yolopc.inference.predictor.Predictor` on the torch backend, batch 1,
in ``--dtype`` (fp16 by default), and times each image end to end: read the JPEG (reduced-scale
decoding, as ``yolopc predict`` without ``--save-img``), letterbox, network, NMS, pose
(``Results.to_dict()``). It also times the network alone on a fixed input. Without
``--weights`` the network is the ``--model`` preset with random weights (the time per image
does not depend on them, up to NMS over a few more or fewer boxes).

    python benchmarks/gpu_throughput.py                          # yolo-pc, cuda, fp16, 640
    python benchmarks/gpu_throughput.py --weights best.pt --source photos/
    python benchmarks/gpu_throughput.py --device cpu --dtype fp32 --images 5   # a dry run

Photos: ``--source`` (a folder of JPEGs), else ``--images`` synthetic 1280 x 960 scenes written
to a temporary folder. Prints a table and writes ``docs/results/gpu_throughput.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from helpers import RESULTS

PAPER_IMAGES_PER_S = 30.3
"""The full YOLO-PC at 640 px on an RTX 4060 (the paper's deployment figure)."""


def photos(source: Path | None, count: int, size: tuple[int, int], folder: Path) -> list[Path]:
    """``count`` JPEGs: from ``source`` (cycled when it holds fewer), else synthetic scenes."""
    if source is not None:
        found = sorted(p for p in source.iterdir() if p.suffix.lower() in (".jpg", ".jpeg"))
        if not found:
            sys.exit(f"{source}: no .jpg or .jpeg files")
        return [found[i % len(found)] for i in range(count)]
    from yolopc.data.synth import generate_scene

    paths = []
    for i in range(min(count, 20)):  # 20 distinct scenes, cycled
        path = folder / f"scene_{i:02d}.jpg"
        cv2.imwrite(str(path), generate_scene(i, size=size).image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        paths.append(path)
    return [paths[i % len(paths)] for i in range(count)]


def seconds_each(run, count: int, warmup: int, synchronize) -> list[float]:
    """Wall seconds of ``run(i)`` for i in range(count), after ``warmup`` untimed calls."""
    for i in range(warmup):
        run(i)
    synchronize()
    times = []
    for i in range(count):
        start = time.perf_counter()
        run(i)
        synchronize()
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, help="a trained checkpoint (.pt)")
    parser.add_argument("--model", default="yolo-pc", help="preset without --weights")
    parser.add_argument("--imgsz", type=int, default=640)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--dtype", default="fp16", choices=["fp32", "fp16", "bf16"])
    parser.add_argument("--images", type=int, default=300, help="timed images")
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--source", type=Path, help="a folder of JPEGs (else synthetic)")
    parser.add_argument("--photo-size", type=int, nargs=2, default=[1280, 960],
                        metavar=("W", "H"), help="size of the synthetic photos")
    parser.add_argument("--target", type=float, default=PAPER_IMAGES_PER_S,
                        help="images/s to reach end to end (the paper's 30.3)")
    parser.add_argument("--out", type=Path, default=RESULTS / "gpu_throughput.json")
    args = parser.parse_args()

    import torch

    from yolopc.api import YOLOPC
    from yolopc.inference.predictor import Predictor, TorchBackend

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        sys.exit("no CUDA device here: this check needs a GPU (or --device cpu for a dry run)")
    torch.manual_seed(0)
    yolopc = YOLOPC.load(args.weights) if args.weights else YOLOPC.from_preset(args.model)
    backend = TorchBackend(yolopc.model, args.imgsz, device=args.device, dtype=args.dtype)
    predictor = Predictor(backend, keep_images=False)
    device = torch.device(args.device)
    synchronize = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (
        lambda: None)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else (
        platform.processor() or platform.machine())

    with tempfile.TemporaryDirectory() as tmp:
        paths = photos(args.source, args.images + args.warmup, tuple(args.photo_size), Path(tmp))
        end_to_end = seconds_each(lambda i: predictor(paths[i])[0].to_dict(), args.images,
                                  args.warmup, synchronize)
        images = np.random.default_rng(0).random((1, 3, args.imgsz, args.imgsz), np.float32)
        network = seconds_each(lambda i: backend(images), args.images, args.warmup, synchronize)

    rows = {}
    for label, times in (("end to end", end_to_end), ("network (fixed input)", network)):
        median = statistics.median(times)
        rows[label] = {"median_ms": median * 1e3, "images_per_s": 1 / median,
                       "mean_images_per_s": len(times) / sum(times)}
    reached = rows["end to end"]["images_per_s"] >= args.target
    model = str(args.weights) if args.weights else f"{args.model} (random weights)"
    print(f"{model} on {name} ({args.device}), {args.dtype}, {args.imgsz} px, batch 1, "
          f"median of {args.images} after {args.warmup}")
    print(f"{'':24s} {'median ms':>10s} {'images/s':>9s} {'mean img/s':>11s}")
    for label, row in rows.items():
        print(f"{label:24s} {row['median_ms']:10.2f} {row['images_per_s']:9.1f} "
              f"{row['mean_images_per_s']:11.1f}")
    print(f"target {args.target} images/s end to end: {'met' if reached else 'not met'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "model": model, "device": args.device, "device_name": name, "dtype": args.dtype,
        "imgsz": args.imgsz, "images": args.images, "warmup": args.warmup,
        "source": str(args.source) if args.source else f"synthetic {args.photo_size}",
        "torch": torch.__version__, "rows": rows, "target_images_per_s": args.target,
        "target_met": reached}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
