"""End-to-end latency per image: read, letterbox, network, NMS, pose, for yolopc and Ultralytics.

For every image size, in one process with the same thread count:

- ``yolo-pc-n`` through :class:`yolopc.inference.predictor.Predictor` with the torch backend
  (fused) and with ONNX Runtime (the exported ``.onnx``), timing ``predictor(path)`` plus
  ``Results.to_dict()`` (which computes the pose lines and angles);
- Ultralytics ``yolov8n-pose`` and ``yolo26n-pose`` (built from their YAML with 2 classes and
  6 keypoints, random weights, offline), exported to ONNX by Ultralytics and run through its own
  ``YOLO(onnx).predict(path)``, which reads, letterboxes, infers and runs its NMS.

Random weights make the NMS input unlike a trained model's: every model runs with the same
``--conf`` (default 0.25) and all produce few or no detections, so the numbers are the fixed
cost per image. The median of ``--runs`` images after ``--warmup`` is reported; each run reads
the file from disk again (the page cache keeps it warm).

    python benchmarks/latency.py                      # 320 and 640 px
    python benchmarks/latency.py --imgsz 320 --runs 20

Prints a table and writes ``benchmarks/results/latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import cv2

from peers import offline_ultralytics

RESULTS = Path(__file__).resolve().parent / "results"
PEERS = ("yolov8n-pose", "yolo26n-pose")


def time_calls(call: Callable[[], Any], runs: int, warmup: int) -> dict[str, float]:
    """Median and minimum milliseconds of ``runs`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        times.append((time.perf_counter() - start) * 1000)
    return {"median_ms": statistics.median(times), "min_ms": min(times)}


def ours(work: Path, imgsz: int, threads: int, conf: float) -> dict[str, Callable]:
    """Predictor calls for yolo-pc-n, torch and ONNX Runtime backends."""
    import torch

    from yolopc import YOLOPC
    from yolopc.inference.onnx_runtime import OnnxPoseModel
    from yolopc.inference.predictor import Predictor, TorchBackend

    torch.set_num_threads(threads)
    model = YOLOPC.from_preset("yolo-pc-n")
    model.imgsz = imgsz
    onnx_path = model.export(path=work / f"yolo-pc-n-{imgsz}.onnx", imgsz=imgsz)
    backends = {"yolo-pc-n torch": TorchBackend(model.model, imgsz),
                "yolo-pc-n onnxruntime": OnnxPoseModel(onnx_path, threads=threads)}
    calls = {}
    for name, backend in backends.items():
        predictor = Predictor(backend, conf=conf, batch=1, keep_images=False)
        calls[name] = lambda p=predictor: [r.to_dict() for r in p(str(work / "image.jpg"))]
    return calls


def peer_yaml(name: str, folder: Path) -> Path:
    """``name``'s model YAML with 2 classes and 6 keypoints, saved under its own name (from
    which Ultralytics takes the scale, ``n``)."""
    import yaml
    from ultralytics.nn.tasks import yaml_model_load

    config = yaml_model_load(f"{name}.yaml")
    config.update(nc=2, kpt_shape=[6, 3])
    config.pop("yaml_file", None)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def peers(work: Path, imgsz: int, conf: float, names: tuple[str, ...]) -> dict[str, Callable]:
    """Ultralytics' own ONNX export and predictor for each peer."""
    from ultralytics import YOLO

    calls = {}
    for name in names:
        folder = work / f"{name}-{imgsz}"
        folder.mkdir(exist_ok=True)
        model = YOLO(str(peer_yaml(name, folder)), task="pose")
        here = Path.cwd()
        os.chdir(folder)  # a model built from YAML is exported into the working folder
        try:
            exported = str(Path(model.export(format="onnx", imgsz=imgsz, simplify=False,
                                             opset=17, device="cpu", verbose=False)).resolve())
        finally:
            os.chdir(here)
        runner = YOLO(exported, task="pose")
        calls[f"{name} onnxruntime"] = lambda r=runner: r.predict(
            str(work / "image.jpg"), imgsz=imgsz, conf=conf, device="cpu", verbose=False)
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--imgsz", type=int, nargs="+", default=[320, 640])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--conf", type=float, default=0.25)
    parser.add_argument("--image-size", type=int, nargs=2, default=[1280, 960],
                        metavar=("W", "H"), help="size of the test photo (synthetic scene)")
    parser.add_argument("--peers", nargs="*", default=list(PEERS))
    parser.add_argument("--out", type=Path, default=RESULTS / "latency.json")
    args = parser.parse_args()

    offline_ultralytics()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    from yolopc.data.synth import generate_scene

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scene = generate_scene(0, seed=0, size=tuple(args.image_size))
        cv2.imwrite(str(work / "image.jpg"), scene.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
        for imgsz in args.imgsz:
            calls = {**ours(work, imgsz, args.threads, args.conf),
                     **peers(work, imgsz, args.conf, tuple(args.peers))}
            # Take turns, one block of runs per model, twice, keeping the better median, so a
            # burst of load from elsewhere does not decide the ranking.
            best: dict[str, dict[str, float]] = {}
            for _ in range(2):
                for name, call in calls.items():
                    timing = time_calls(call, args.runs, args.warmup)
                    if name not in best or timing["median_ms"] < best[name]["median_ms"]:
                        best[name] = timing
            for name, timing in best.items():
                rows.append({"model": name, "imgsz": imgsz, **{k: round(v, 2)
                                                               for k, v in timing.items()}})

    reference = {r["imgsz"]: r["median_ms"] for r in rows if r["model"] == "yolo-pc-n onnxruntime"}
    print(f"end-to-end latency per {args.image_size[0]}x{args.image_size[1]} JPEG, CPU, "
          f"{args.threads} threads, median of {args.runs} (better of 2 rounds)")
    print(f"{'model':26s} {'imgsz':>5s} {'median ms':>10s} {'min ms':>8s} {'vs ours onnx':>12s}")
    for row in rows:
        ratio = row["median_ms"] / reference[row["imgsz"]]
        row["ratio_to_yolo_pc_n_onnx"] = round(ratio, 3)
        print(f"{row['model']:26s} {row['imgsz']:5d} {row['median_ms']:10.1f} "
              f"{row['min_ms']:8.1f} {ratio:11.2f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "threads": args.threads, "runs": args.runs, "conf": args.conf,
        "image_size": args.image_size, "torch": version("torch"),
        "onnxruntime": version("onnxruntime"), "ultralytics": version("ultralytics"),
        "machine": platform.processor() or platform.machine(),
        "load_average": os.getloadavg(), "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
