"""Pretrain ``yolo-pc-n`` on a broad synthetic corpus: the starting weights that ship.

Draws ``--images`` scenes with ``yolopc synth --broad`` (every difficulty, camera distances from
close-ups to tiny shoots, canopy tilts, blur, noise and grade mixes; docs/data.md), converts
them with a small val split, trains ``yolo-pc-n`` with the default recipe for ``--epochs`` (or
about ``--minutes``), records the per-epoch curves, and with ``--ship`` writes the best
checkpoint, its weights in float16, with its ``pretrained`` metadata (corpus recipe, commit,
budget, CPU, val metrics, sha256 of the weights) where ``--weights yolo-pc-n-synth`` finds it.

    python benchmarks/pretrain.py --images 2400 --epochs 24 --imgsz 320 --ship
    python benchmarks/pretrain.py --resume ...      # an interrupted run goes on from last.pt
    python benchmarks/pretrain.py --device cuda --images 8000 --epochs 100 --imgsz 640 --ship

Prints the curves as a table, writes ``--out`` (default ``docs/results/pretrain.json``) and
``<out stem>_curves.png`` beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import time
from pathlib import Path
from typing import Any

import torch

from helpers import RESULTS, WORK, cpu_name
from yolopc.config import TrainConfig
from yolopc.data.convert import ConvertOptions, convert_labelme
from yolopc.data.synth import synthesize
from yolopc.data.synth_variety import (
    BLUR_RANGE,
    BUD2_SHARE_RANGE,
    DISTANCE_RANGE,
    NOISE_RANGE,
    TILT_RANGE,
)
from yolopc.engine.fit import fit
from yolopc.models.checkpoint import load_checkpoint, save_checkpoint
from yolopc.weights import FOLDER, NAMED_WEIGHTS, half_state, state_sha256

CURVES = ("box_AP50", "pose_AP50", "APK", "NME")
NAME = "yolo-pc-n-synth"


def corpus(folder: Path, images: int, seed: int, size: tuple[int, int]) -> Path:
    """The broad corpus, converted with 10% for val and no test split; reused if it exists."""
    yaml_path = folder / "dataset" / "dataset.yaml"
    if not yaml_path.exists():
        summary = synthesize(folder / "labelme", images, seed=seed, size=size, broad=True,
                             progress=True)
        print(json.dumps({k: v for k, v in summary.items() if k != "folder"}), flush=True)
        convert_labelme(folder / "labelme", folder / "dataset",
                        ConvertOptions(val_ratio=0.1, test_ratio=0.0, seed=seed), progress=False)
    return yaml_path




def commit() -> str | None:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=False, cwd=Path(__file__).parent)
    return done.stdout.strip() or None


def read_curves(run: Path) -> list[dict[str, Any]]:
    with (run / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    return [{"epoch": int(r["epoch"]), "seconds": float(r["seconds"]),
             "loss": float(r["train/loss"]),
             **{k: float(r[k]) if r.get(k) not in (None, "") else None for k in CURVES}}
            for r in rows]


def ship(best: Path, recipe: dict[str, Any], curves: list[dict[str, Any]],
         target: Path) -> dict[str, Any]:
    """Write ``best`` with float16 weights and its ``pretrained`` metadata to ``target``."""
    checkpoint = load_checkpoint(best)
    state = half_state(checkpoint["model_state"])
    checkpoint = {k: v for k, v in checkpoint.items() if k not in ("train_state", "model_state")}
    checkpoint["model_state"] = state
    checkpoint["pretrained"] = {"name": NAME, "corpus": recipe, "commit": commit(),
                                "epochs": len(curves),
                                "train_seconds": round(sum(c["seconds"] for c in curves), 1),
                                "cpu": cpu_name(), "val": curves[-1] if curves else {},
                                "weights_sha256": state_sha256(state)}
    save_checkpoint(target, checkpoint)
    return checkpoint["pretrained"]


def plot(curves: list[dict[str, Any]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(CURVES), figsize=(4 * len(CURVES), 3.2))
    for axis, key in zip(axes, CURVES):
        axis.plot([c["epoch"] for c in curves], [c[key] for c in curves], marker=".")
        axis.set_title(f"val {key}")
        axis.set_xlabel("epoch")
        axis.grid(alpha=0.3)
    figure.suptitle("yolo-pc-n pretrained on the broad synthetic corpus")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--images", type=int, default=2400, help="scenes in the corpus")
    parser.add_argument("--seed", type=int, default=1000,
                        help="corpus seed (the tests, the demo and the ladder use 0-10)")
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    parser.add_argument("--epochs", type=int, default=24)
    parser.add_argument("--minutes", type=float, default=0.0, help="about this long instead")
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--work", type=Path, default=WORK / "pretrain")
    parser.add_argument("--out", type=Path, default=RESULTS / "pretrain.json")
    parser.add_argument("--resume", action="store_true", help="go on from the run's last.pt")
    parser.add_argument("--ship", action="store_true",
                        help=f"write the best checkpoint to yolopc/weights/{NAMED_WEIGHTS[NAME]}")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    data = corpus(args.work / "corpus", args.images, args.seed, tuple(args.size))
    last = args.work / "runs" / "yolo-pc-n" / "weights" / "last.pt"
    if args.resume and last.is_file():
        config = TrainConfig(resume=str(last))
    else:
        config = TrainConfig(data=str(data), model="yolo-pc-n", epochs=args.epochs,
                             imgsz=args.imgsz, batch=args.batch, workers=args.workers,
                             device=args.device, project=str(args.work / "runs"),
                             name="yolo-pc-n", exist_ok=True, patience=0,
                             time_limit=args.minutes)
    started = time.perf_counter()
    run = fit(config, progress=False)
    curves = read_curves(run)
    recipe = {"generator": "yolopc synth --broad", "images": args.images, "seed": args.seed,
              "size": list(args.size), "distance": list(DISTANCE_RANGE),
              "tilt": list(TILT_RANGE), "blur": list(BLUR_RANGE), "noise": list(NOISE_RANGE),
              "bud2_share": list(BUD2_SHARE_RANGE), "val_share": 0.1}
    result = {"recipe": recipe, "imgsz": args.imgsz, "batch": args.batch,
              "device": args.device, "threads": args.threads, "cpu": cpu_name(),
              "wall_seconds": round(time.perf_counter() - started, 1), "curves": curves}
    if args.ship:
        result["shipped"] = ship(run / "weights" / "best.pt", recipe, curves,
                                 FOLDER / NAMED_WEIGHTS[NAME])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    plot(curves, args.out.with_name(f"{args.out.stem}_curves.png"))
    print(f"{'epoch':>5} {'s':>7} {'loss':>7} " + " ".join(f"{k:>9}" for k in CURVES))
    for c in curves:
        print(f"{c['epoch']:>5} {c['seconds']:>7.1f} {c['loss']:>7.3f} "
              + " ".join(f"{c[k]:>9.4f}" if c[k] is not None else f"{'-':>9}" for k in CURVES))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
