"""Starting weights against training from scratch, at equal CPU minutes, on data unlike the
pretraining corpus.

On a held-out synthetic set (by default another seed, image size and difficulty than the
broad corpus of ``benchmarks/pretrain.py``), for each budget of ``--minutes``:
``yolo-pc-n`` from scratch, ``yolo-pc-n`` fine-tuned from ``--weights`` (default the shipped
``yolo-pc-n-synth``) and Ultralytics ``yolov8n-pose`` from scratch (no Ultralytics weights can
be downloaded offline), each trained by ``benchmarks/learning.py`` for about that long and
scored on the test split by ``yolopc val``. ``--epochs N`` adds a run of every model at equal
epochs instead of equal minutes. The budgets are added to those already in ``--out`` for the
same held-out set and the same scratch network (``--fresh`` starts over), so they can be
measured one session at a time. ``--scratch KEY=VALUE ...`` changes the scratch network
(``model.kpt_refine=0 model.kpt_refine_top=0``: the nano before its keypoint refiner, as the
shipped weights are).

    python benchmarks/finetune.py --minutes 5 15 30
    python benchmarks/finetune.py --minutes 5 --epochs 10 --synth 320 --size 800 600

Prints the test table with the fine-tuned / scratch ratios, writes ``--out`` (default
``docs/results/finetune.json``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from helpers import RESULTS, WORK, cpu_name, model_config
from yolopc.config import parse_overrides

COLUMNS = ("box_AP50", "pose_AP50", "APK", "NME")
HERE = Path(__file__).resolve().parent


def budget_run(args: argparse.Namespace, budget: list[str], tag: str) -> list[dict[str, Any]]:
    """One learning.py call: every model at one budget; its rows."""
    out = args.work / f"{tag}.json"
    command = [sys.executable, str(HERE / "learning.py"), "--synth", str(args.synth),
               "--size", *map(str, args.size), "--difficulty", args.difficulty,
               "--test-count", str(args.test_count), "--seed", str(args.seed),
               "--imgsz", str(args.imgsz), "--batch", str(args.batch),
               "--threads", str(args.threads), "--work", str(args.work), "--out", str(out),
               "--models", "yolo-pc-n", *args.peers,
               "--variant", f"fine-tuned weights={args.weights}", *budget]
    if args.scratch:
        command += ["--no-default", "--variant", "scratch " + " ".join(args.scratch)]
    print("==", " ".join(command), flush=True)
    subprocess.run(command, check=True)
    return json.loads(out.read_text())["rows"]


def scratch_model(changes: list[str]) -> dict[str, Any]:
    """The scratch network's ModelConfig as JSON holds it: the preset with ``model.KEY``
    changes (a budget is only added to those of the same network)."""
    overrides = parse_overrides(changes)
    if any(not k.startswith("model.") for k in overrides):
        raise SystemExit(f"--scratch {changes}: give model.KEY=VALUE changes of the network")
    fields = {k.removeprefix("model."): v for k, v in overrides.items()}
    return json.loads(json.dumps(model_config("yolo-pc-n", fields).to_dict()))


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Test metrics per model and the fine-tuned / scratch ratios."""
    table = {r["label"]: {k: r["test"].get(k) for k in COLUMNS} | {
        "train_seconds": r["train_seconds"], "epochs": len(r.get("epochs") or [])
        or r.get("trained_epochs")} for r in rows}
    scratch = table.get("yolo-pc-n") or table.get("yolo-pc-n scratch")
    tuned = table.get("yolo-pc-n fine-tuned")
    ratios = {}
    if scratch and tuned:
        ratios = {k: (tuned[k] / scratch[k] if scratch[k] else None) for k in COLUMNS}
    return {"models": table, "fine_tuned_over_scratch": ratios, "cpu": cpu_name()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[5.0, 15.0, 30.0])
    parser.add_argument("--epochs", type=int, default=0, help="also a run at equal epochs")
    parser.add_argument("--weights", default="yolo-pc-n-synth")
    parser.add_argument("--peers", nargs="*", default=["yolov8n-pose"])
    parser.add_argument("--synth", type=int, default=320, help="held-out scenes")
    parser.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"))
    parser.add_argument("--difficulty", default="hard")
    parser.add_argument("--test-count", type=int, default=60)
    parser.add_argument("--seed", type=int, default=77)
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--work", type=Path, default=WORK / "finetune")
    parser.add_argument("--out", type=Path, default=RESULTS / "finetune.json")
    parser.add_argument("--scratch", nargs="+", default=[], metavar="model.KEY=VALUE",
                        help="changes to the scratch network (default: the yolo-pc-n preset)")
    parser.add_argument("--fresh", action="store_true",
                        help="drop the budgets already in --out instead of adding to them")
    args = parser.parse_args()

    setup = {"held_out": {"scenes": args.synth, "size": list(args.size),
                          "difficulty": args.difficulty, "test": args.test_count,
                          "seed": args.seed},
             "imgsz": args.imgsz, "weights": args.weights,
             "scratch_model": scratch_model(args.scratch)}
    results: dict[str, Any] = setup | {"budgets": {}}
    if args.out.exists() and not args.fresh:  # keep what an earlier run of this setup measured
        earlier = json.loads(args.out.read_text())
        if all(earlier.get(k) == v for k, v in setup.items()):
            results["budgets"] = earlier.get("budgets", {})
    budgets = [(f"{m:g}min", ["--minutes", f"{m:g}"]) for m in args.minutes]
    if args.epochs:
        budgets.append((f"{args.epochs}ep", ["--epochs", str(args.epochs)]))
    for tag, budget in budgets:
        results["budgets"][tag] = summary(budget_run(args, budget, tag))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))
    print(f"\n{'budget':<8} {'model':<22} " + " ".join(f"{k:>9}" for k in COLUMNS))
    for tag, result in results["budgets"].items():
        for label, row in result["models"].items():
            print(f"{tag:<8} {label:<22} " + " ".join(
                f"{row[k]:>9.3f}" if row[k] is not None else f"{'-':>9}" for k in COLUMNS))
        ratio = result["fine_tuned_over_scratch"]
        print(f"{tag:<8} {'fine-tuned / scratch':<22} " + " ".join(
            f"{ratio[k]:>8.2f}x" if ratio.get(k) else f"{'-':>9}" for k in COLUMNS))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
