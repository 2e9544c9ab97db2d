"""End-to-end latency per image (read, letterbox, network, NMS, pose) of every precision path,
with its accuracy, for yolopc and Ultralytics' nano pose models, in one run.

Rows, for every image size, in one process with the same thread count:

- ``yolo-pc-n torch fp32`` and ``torch bf16`` (bf16 only on a CPU that computes it natively,
  AVX-512 BF16 or AMX): :class:`yolopc.inference.predictor.Predictor` on a
  :class:`~yolopc.inference.predictor.TorchBackend`, timing ``predictor(path)`` plus
  ``Results.to_dict()`` (which computes the pose lines and angles);
- ``yolo-pc-n onnxruntime fp32`` and ``onnxruntime int8`` (int8 with ``--data``: ``yolopc
  export --int8``: calibrated on 64 images of its train split, the neck float), and with
  ``--int8-float MODULE ...`` also ``onnxruntime int8 float:MODULE+...`` with those modules
  kept float instead (``none``: the whole network but the head in int8);
- Ultralytics ``yolov8n-pose`` and ``yolo26n-pose``, exported to ONNX by Ultralytics, float and
  int8 (its ``quantize=8`` ONNX Runtime path, calibrated on ``--data``), run through its own
  ``YOLO(onnx).predict(path)``, which reads, letterboxes, infers and runs its NMS.

With ``--weights`` (ours) and ``--peer-weights NAME=PATH`` the models are trained checkpoints;
without, random weights built from the presets and YAMLs (offline), whose numbers are the fixed
cost per image only. With ``--data``, every row is also scored on ``--split`` (default test) at
its image size: box AP50, pose AP50, APK, NME (yolopc's metrics, docs/design.md section 4; ours
through the very backend timed, Ultralytics' through its predictions on the split's images).
With ``--rss``, a fresh process per model and runtime loads it and predicts one image, and its
peak resident memory is reported.

The median of ``--runs`` images after ``--warmup`` is reported, the better of two rounds taken
in turns; each run reads the file from disk again (the page cache keeps it warm).

    python benchmarks/latency.py                      # random weights, 320 and 640 px
    python benchmarks/latency.py --weights best.pt --data DATA \\
        --peer-weights yolov8n-pose=v8n.pt yolo26n-pose=26n.pt --rss

Prints a table and writes ``docs/results/latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import cv2

from helpers import RESULTS
from helpers.peers import offline_ultralytics, score_split, ultralytics_predictions

PEERS = ("yolov8n-pose", "yolo26n-pose")
OURS = "yolo-pc-n"
METRICS = ("box_AP50", "pose_AP50", "APK", "NME")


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


class Row:
    """One model and precision: its timed call, and how to score it."""

    def __init__(self, name: str, call: Callable[[], Any],
                 score: Callable[[], dict[str, Any]] | None, files: dict[str, Path]) -> None:
        self.name, self.call, self.score, self.files = name, call, score, files


def ours(work: Path, imgsz: int, threads: int, conf: float, weights: Path | None,
         data: Path | None, split: str, int8_float: tuple[str, ...] = ()) -> list[Row]:
    """yolo-pc-n through the predictor: torch fp32 and bf16, ONNX Runtime float and int8."""
    import torch

    from yolopc import YOLOPC
    from yolopc.data.dataset import TeaShootDataset, build_dataloader
    from yolopc.engine.evaluate import evaluate_backend
    from yolopc.export.quantize import float_modules_from_words, quantize_onnx
    from yolopc.inference.onnx_runtime import OnnxPoseModel
    from yolopc.inference.predictor import Predictor, TorchBackend

    torch.set_num_threads(threads)
    model = YOLOPC.load(weights) if weights else YOLOPC.from_preset(OURS)
    model.imgsz = imgsz
    checkpoint = work / f"{OURS}.pt"
    if not checkpoint.exists():
        model.save(checkpoint)
    onnx_path = model.export(path=work / f"{OURS}-{imgsz}.onnx", imgsz=imgsz)
    fp32 = TorchBackend(model.model, imgsz, dtype="fp32")
    backends = {f"{OURS} torch fp32": (fp32, checkpoint)}
    if fp32.native_half() == "bf16":
        backends[f"{OURS} torch bf16"] = (TorchBackend(model.model, imgsz, dtype="bf16"),
                                          checkpoint)
    backends[f"{OURS} onnxruntime fp32"] = (OnnxPoseModel(onnx_path, threads=threads),
                                            onnx_path)
    if data is not None:
        int8 = quantize_onnx(onnx_path, data)
        backends[f"{OURS} onnxruntime int8"] = (OnnxPoseModel(int8, threads=threads), int8)
    if data is not None and int8_float:
        kept = "+".join(int8_float)
        int8 = quantize_onnx(onnx_path, data, out=work / f"{OURS}-{imgsz}-float-{kept}.int8.onnx",
                             float_modules=float_modules_from_words(int8_float))
        backends[f"{OURS} onnxruntime int8 float:{kept}"] = (
            OnnxPoseModel(int8, threads=threads), int8)

    def scorer(backend: Any) -> Callable[[], dict[str, Any]] | None:
        if data is None:
            return None

        def score() -> dict[str, Any]:
            dataset = TeaShootDataset(data, split, imgsz)
            loader = build_dataloader(dataset, 8, workers=0)
            return evaluate_backend(backend, loader, sigmas=dataset.info.eval_oks_sigmas,
                                    progress=False)
        return score

    rows = []
    for name, (backend, file) in backends.items():
        predictor = Predictor(backend, conf=conf, batch=1, keep_images=False)
        rows.append(Row(name, lambda p=predictor: [r.to_dict() for r in p(str(work / "image.jpg"))],
                        scorer(backend), {"torch" if file.suffix == ".pt" else "onnx": file}))
    return rows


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


def _ultralytics_export(source: str, folder: Path, imgsz: int, **extra: Any) -> Path:
    """Ultralytics' ONNX export of ``source`` into ``folder`` (a YAML-built model exports into
    the working folder, so work there)."""
    from ultralytics import YOLO

    from yolopc.export.quantize import quiet_quantiser

    here = Path.cwd()
    os.chdir(folder)
    try:
        model = YOLO(source, task="pose")
        with quiet_quantiser():  # its int8 path calibrates with ONNX Runtime's tools too
            exported = model.export(format="onnx", imgsz=imgsz, simplify=False, opset=17,
                                    device="cpu", verbose=False, **extra)
        return Path(exported).resolve()
    finally:
        os.chdir(here)


def peers(work: Path, imgsz: int, conf: float, names: tuple[str, ...],
          weights: dict[str, Path], data: Path | None, split: str) -> list[Row]:
    """Ultralytics' own ONNX exports (float, and int8 with data) and predictor for each peer."""
    from ultralytics import YOLO

    from yolopc.data.formats import load_dataset_yaml

    rows = []
    for name in names:
        folder = work / f"{name}-{imgsz}"
        folder.mkdir(exist_ok=True)
        checkpoint = work / f"{name}.pt"
        if not checkpoint.exists():
            if name in weights:
                shutil.copyfile(weights[name], checkpoint)
            else:
                YOLO(str(peer_yaml(name, work)), task="pose").save(checkpoint)
        exports = {}
        if data is not None:  # Ultralytics removes the float file it quantised: int8 first
            int8 = _ultralytics_export(str(checkpoint), folder, imgsz, quantize=8,
                                       data=str(load_dataset_yaml(data).root / "dataset.yaml"))
            exports["int8"] = int8.rename(folder / f"{name}-int8.onnx")
        exports["fp32"] = _ultralytics_export(str(checkpoint), folder, imgsz)
        for precision, exported in sorted(exports.items()):
            runner = YOLO(str(exported), task="pose")

            def call(r: Any = runner) -> Any:
                return r.predict(str(work / "image.jpg"), imgsz=imgsz, conf=conf, device="cpu",
                                 verbose=False)
            score = None
            if data is not None:
                def score(path: Path = exported) -> dict[str, Any]:
                    images = load_dataset_yaml(data).image_dir(split)
                    return score_split(ultralytics_predictions(path, images, imgsz), data,
                                       split)
            rows.append(Row(f"{name} onnxruntime {precision}", call, score,
                            {"onnx": exported, "torch": checkpoint}))
    return rows


RSS_SCRIPTS = {
    "yolopc": """
import sys
from yolopc.inference.predictor import Predictor, load_backend
backend = load_backend(sys.argv[1], threads={threads})
Predictor(backend, batch=1, keep_images=False)(sys.argv[2])
""",
    "ultralytics": """
import sys
from ultralytics import YOLO
YOLO(sys.argv[1], task="pose").predict(sys.argv[2], device="cpu", verbose=False)
""",
}
RSS_TAIL = """
from pathlib import Path
for line in Path("/proc/self/status").read_text().splitlines():
    if line.startswith("VmHWM:"):
        print(int(line.split()[1]) / 1024)
"""


def peak_rss(kind: str, model_file: Path, image: Path, threads: int) -> float:
    """Peak RSS (MiB) of a fresh Python that loads ``model_file`` and predicts ``image``."""
    script = RSS_SCRIPTS[kind].format(threads=threads) + RSS_TAIL
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    done = subprocess.run([sys.executable, "-c", script, str(model_file), str(image)],
                          capture_output=True, text=True, env=env, check=False, timeout=600)
    if done.returncode:
        raise RuntimeError(f"peak RSS of {model_file} failed:\n{done.stderr[-2000:]}")
    return float(done.stdout.strip().splitlines()[-1])


def _peer_weights(pairs: list[str]) -> dict[str, Path]:
    found = {}
    for pair in pairs:
        name, _, path = pair.partition("=")
        if not path or not Path(path).is_file():
            raise SystemExit(f"--peer-weights {pair!r}: give NAME=PATH of an existing checkpoint")
        found[name] = Path(path)
    return found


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
    parser.add_argument("--weights", type=Path, help="a trained yolopc checkpoint")
    parser.add_argument("--peer-weights", nargs="*", default=[], metavar="NAME=PATH",
                        help="trained Ultralytics checkpoints, e.g. yolov8n-pose=best.pt")
    parser.add_argument("--data", type=Path, help="dataset: int8 calibration and accuracy")
    parser.add_argument("--split", default="test", help="split scored with --data (test)")
    parser.add_argument("--int8-float", nargs="*", default=[], metavar="MODULE",
                        help="also an int8 row with these modules kept float instead of the "
                             "neck (none: no module)")
    parser.add_argument("--rss", action="store_true",
                        help="peak RSS of a fresh process per model and runtime")
    parser.add_argument("--out", type=Path, default=RESULTS / "latency.json")
    args = parser.parse_args()

    offline_ultralytics()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    from yolopc.data.synth import generate_scene

    peer_weights = _peer_weights(args.peer_weights)
    rows: list[dict[str, Any]] = []
    rss: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        image = work / "image.jpg"
        scene = generate_scene(0, seed=0, size=tuple(args.image_size))
        cv2.imwrite(str(image), scene.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
        for imgsz in args.imgsz:
            found = [*ours(work, imgsz, args.threads, args.conf, args.weights, args.data,
                           args.split, tuple(args.int8_float)),
                     *peers(work, imgsz, args.conf, tuple(args.peers), peer_weights, args.data,
                            args.split)]
            # Take turns, one block of runs per model, twice, keeping the better median, so a
            # burst of load from elsewhere does not decide the ranking.
            best: dict[str, dict[str, float]] = {}
            for _ in range(2):
                for row in found:
                    timing = time_calls(row.call, args.runs, args.warmup)
                    if row.name not in best or timing["median_ms"] < best[row.name]["median_ms"]:
                        best[row.name] = timing
            for row in found:
                entry = {"model": row.name, "imgsz": imgsz,
                         **{k: round(v, 2) for k, v in best[row.name].items()}}
                if row.score is not None:
                    metrics = row.score()
                    entry.update({k: round(float(metrics[k]), 4) for k in METRICS})
                rows.append(entry)
            if args.rss and imgsz == args.imgsz[0]:
                for row in found:
                    if "int8" in row.name or "bf16" in row.name:
                        continue
                    kind = "yolopc" if row.name.startswith(OURS) else "ultralytics"
                    for runtime, file in sorted(row.files.items()):
                        label = row.name.split(" onnxruntime")[0].split(" torch")[0]
                        rss.append({"model": label, "runtime": runtime, "imgsz": imgsz,
                                    "peak_rss_mib": round(peak_rss(kind, file, image,
                                                                   args.threads), 1)})

    report(rows, rss, args)


def report(rows: list[dict[str, Any]], rss: list[dict[str, Any]],
           args: argparse.Namespace) -> None:
    """Print the tables (ratios to yolov8n-pose's float ONNX at the same size); write JSON."""
    reference = {r["imgsz"]: r["median_ms"] for r in rows
                 if r["model"] == "yolov8n-pose onnxruntime fp32"}
    ours_float = {r["imgsz"]: r for r in rows if r["model"] == f"{OURS} onnxruntime fp32"}
    print(f"end-to-end latency per {args.image_size[0]}x{args.image_size[1]} JPEG, CPU, "
          f"{args.threads} threads, median of {args.runs} (better of 2 rounds)"
          + (f"; accuracy on {args.data} {args.split}" if args.data else ""))
    header = f"{'model':40s} {'imgsz':>5s} {'median ms':>10s} {'min ms':>8s} {'vs v8n':>7s}"
    print(header + ("  " + " ".join(f"{m:>9s}" for m in METRICS) if args.data else ""))
    for row in rows:
        ratio = row["median_ms"] / reference[row["imgsz"]] if row["imgsz"] in reference else None
        row["ratio_to_yolov8n_pose_onnx"] = round(ratio, 3) if ratio else None
        line = (f"{row['model']:40s} {row['imgsz']:5d} {row['median_ms']:10.1f} "
                f"{row['min_ms']:8.1f} " + (f"{ratio:6.2f}x" if ratio else f"{'-':>7s}"))
        if args.data:
            line += "  " + " ".join(f"{row.get(m, float('nan')):9.3f}" for m in METRICS)
        print(line)
    for row in rows:  # int8 against our own float model: speed-up and accuracy cost
        if row["model"].startswith(f"{OURS} onnxruntime int8"):
            base = ours_float[row["imgsz"]]
            row["speedup_vs_float"] = round(base["median_ms"] / row["median_ms"], 3)
            kind = row["model"].removeprefix(f"{OURS} onnxruntime ")
            print(f"{OURS} {kind} at {row['imgsz']}: {row['speedup_vs_float']:.2f}x faster than "
                  "its float ONNX" + ("".join(
                      f", {m} {row[m] - base[m]:+.3f}" for m in METRICS) if args.data else ""))
    if rss:
        print(f"\npeak RSS of a fresh process that loads the model and predicts one image, "
              f"{rss[0]['imgsz']} px")
        for entry in rss:
            peer = next((e for e in rss if e["model"] == "yolov8n-pose"
                         and e["runtime"] == entry["runtime"]), None)
            ratio = entry["peak_rss_mib"] / peer["peak_rss_mib"] if peer else None
            entry["ratio_to_yolov8n_pose"] = round(ratio, 3) if ratio else None
            print(f"{entry['model']:16s} {entry['runtime']:6s} {entry['peak_rss_mib']:8.1f} MiB"
                  + (f" {ratio:6.2f}x" if ratio else ""))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "threads": args.threads, "runs": args.runs, "conf": args.conf,
        "image_size": args.image_size, "weights": str(args.weights) if args.weights else None,
        "peer_weights": args.peer_weights, "data": str(args.data) if args.data else None,
        "split": args.split, "torch": version("torch"),
        "onnxruntime": version("onnxruntime"), "ultralytics": version("ultralytics"),
        "machine": platform.processor() or platform.machine(),
        "load_average": os.getloadavg(), "rows": rows, "peak_rss": rss}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
