"""The paper's Table 3 (the ablation) and Table 4 (the peers) on one converted dataset.

    python benchmarks/paper_tables.py --synth 240 --epochs 30 --imgsz 320 --batch 16
    python benchmarks/paper_tables.py --data /data/tea/dataset.yaml --scale "" --epochs 300 \\
        --rcnn-minutes 600 --resume --report

- **Table 3**: the five presets of the ablation (``yolov7-w6-pose``, ``ghost``, ``ghost-ela``,
  ``ghost-ela-dsconv``, ``yolo-pc``) at one scale (``--scale``: ``n`` by default on a CPU,
  ``""`` the paper's full size), each trained by ``fit`` with the default ``TrainConfig`` and
  the same budget once per seed of ``--seeds`` (default 0 1 2).
- **Table 4**: ``yolo-pc`` and ``yolov7-w6-pose`` of those runs beside Ultralytics'
  ``yolov8n-pose``, ``yolo12n-pose`` and ``yolo26n-pose`` (from their YAML with their own
  defaults, as ``learning.py`` trains them) and torchvision's Keypoint R-CNN, trained from
  scratch here (``helpers.keypointrcnn``). YOLOv5s6-pose ships in no package: its row says so.

Every run is scored on the test split by ``yolopc val`` (Ultralytics and Keypoint R-CNN through
a COCO results file, ``--gt``/``--predictions``). A table's row is one model: over its seeds,
the mean, the sample standard deviation and the range of Bud1, Bud2 and overall box AP50, pose
AP50, APK (APs and APK in %, as the paper prints them) and NME, then its parameters and GFLOPs
of one 640 x 640 image; under it, the paper's own row. The paper's speed column (FPS on an
RTX 4060) is kept in the JSON, not measured here (``gpu_throughput.py`` does that).

Budgets: designed for 30 epochs at 320 px on the synthetic set of ``--synth 240``, enough to
run the machinery (4-11 minutes a nano run on a 2-core AMD EPYC: docs/paper_tables.md took
about 2.5 hours), not to reach the paper's numbers (300 epochs of 1600 photos at batch 16 on a
GPU). ``--minutes M`` trains every model for about M minutes instead. Keypoint R-CNN stops at
``--epochs`` or after ``--rcnn-minutes``, whichever comes first: a training step costs it about
2 s an image at 320 px there (3-7 minutes an epoch of that set).

Writes ``--out`` (default ``docs/results/paper_tables.json``: the settings, the CPU, the budget
and test metrics of every (model, seed) run, the summaries, the paper's values) and the two
tables in Markdown beside it (``.md``). ``--resume`` keeps the finished runs of ``--out`` and
skips them (an interrupted yolopc run continues from its ``last.pt``); ``--append`` keeps them
and runs again those asked for. ``--report`` then writes ``yolopc report`` for the best seed
(test box AP50) of every yolopc model to ``WORK/report`` (peers are in the tables only).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from helpers import RESULTS, WORK, cpu_name, package_version
from helpers.keypointrcnn import build_keypointrcnn, predict_keypointrcnn, train_keypointrcnn
from helpers.peers import is_peer, offline_ultralytics, peer_model
from learning import code_version, run_ours, run_peer, synthetic_dataset, yolopc_val
from yolopc.data.formats import load_dataset_yaml
from yolopc.metrics.coco_files import coco_results
from yolopc.models.summary import model_info
from yolopc.models.yolo_pose import SCALES, YOLOPose, preset

ABLATION = ("yolov7-w6-pose", "ghost", "ghost-ela", "ghost-ela-dsconv", "yolo-pc")
ULTRALYTICS = ("yolov8n-pose", "yolo12n-pose", "yolo26n-pose")
KEYPOINT_RCNN = "keypoint-rcnn"
NO_PACKAGE = {"yolov5s6-pose": "not run: no package ships it"}
COST_SIZE = 640
SETTINGS = ("data", "epochs", "minutes", "imgsz", "batch", "workers", "threads")
"""Settings that every run of one JSON shares (checked by ``--resume`` and ``--append``);
Keypoint R-CNN's own cap and batch are kept in its rows (``budget``)."""

COLUMNS = (("bud1_box_AP50", "Bud1 box AP50"), ("bud2_box_AP50", "Bud2 box AP50"),
           ("box_AP50", "box AP50"), ("pose_AP50", "pose AP50"), ("APK", "APK"),
           ("NME", "NME"))
"""Test metrics of a row, in the paper's order: APs and APK in %, NME a fraction."""

# The paper's Table 3 (ablation; 300 epochs, batch 16): box AP50 of Bud1, Bud2 and both, pose
# AP50, APK (printed there as a fraction, here in %), params (M) and GFLOPs at 640. Table 3
# has no NME column: None.
PAPER_TABLE_3: dict[str, dict[str, float | None]] = {
    "yolov7-w6-pose": {"bud1_box_AP50": 82.7, "bud2_box_AP50": 89.5, "box_AP50": 86.1,
                       "pose_AP50": 79.6, "APK": 81.7, "NME": None, "params_m": 79.93,
                       "gflops": 101.0},
    "ghost": {"bud1_box_AP50": 79.5, "bud2_box_AP50": 86.6, "box_AP50": 83.05,
              "pose_AP50": 78.4, "APK": 80.1, "NME": None, "params_m": 49.29, "gflops": 60.1},
    "ghost-ela": {"bud1_box_AP50": 88.8, "bud2_box_AP50": 90.9, "box_AP50": 89.85,
                  "pose_AP50": 82.4, "APK": 88.4, "NME": None, "params_m": 50.34,
                  "gflops": 60.5},
    "ghost-ela-dsconv": {"bud1_box_AP50": 90.9, "bud2_box_AP50": 92.2, "box_AP50": 91.55,
                         "pose_AP50": 89.5, "APK": 90.7, "NME": None, "params_m": 64.94,
                         "gflops": 115.2},
    "yolo-pc": {"bud1_box_AP50": 91.5, "bud2_box_AP50": 93.2, "box_AP50": 92.35,
                "pose_AP50": 89.7, "APK": 90.9, "NME": None, "params_m": 64.94, "gflops": 115.2},
}

# The paper's Table 4 (peers): its row name, box AP50 of Bud1 and Bud2, pose AP50, APK (%),
# NME, params (M), GFLOPs and FPS (RTX 4060). Table 4 has no box AP50 over both grades: None,
# except for the two models that Table 3 gives it for. Its YOLOv8 row is the x size (we train
# the nano); YOLOv5s6-pose ships in no package; yolo26n-pose is not in the paper.
PAPER_TABLE_4: dict[str, dict[str, Any]] = {
    KEYPOINT_RCNN: {"paper_name": "Keypoint RCNN", "bud1_box_AP50": 70.4,
                    "bud2_box_AP50": 71.1, "box_AP50": None, "pose_AP50": 71.3, "APK": 80.1,
                    "NME": 0.074, "params_m": 159.05, "gflops": 384.86, "fps": 12.0},
    "yolov5s6-pose": {"paper_name": "YOLOv5s6-Pose", "bud1_box_AP50": 72.7,
                      "bud2_box_AP50": 78.4, "box_AP50": None, "pose_AP50": 77.1, "APK": 79.4,
                      "NME": 0.068, "params_m": 76.7, "gflops": 111.4, "fps": 45.0},
    "yolov7-w6-pose": {"paper_name": "YOLOv7-w6-pose", "bud1_box_AP50": 82.7,
                       "bud2_box_AP50": 89.5, "box_AP50": 86.1, "pose_AP50": 79.6,
                       "APK": 81.7, "NME": 0.064, "params_m": 79.93, "gflops": 101.0,
                       "fps": 41.6},
    "yolov8n-pose": {"paper_name": "YOLOv8x-pose", "bud1_box_AP50": 88.0,
                     "bud2_box_AP50": 90.4, "box_AP50": None, "pose_AP50": 82.4, "APK": 88.6,
                     "NME": 0.067, "params_m": 69.4, "gflops": 126.0, "fps": 60.7},
    "yolo12n-pose": {"paper_name": "YOLOv12n-pose", "bud1_box_AP50": 88.4,
                     "bud2_box_AP50": 90.9, "box_AP50": None, "pose_AP50": 88.3, "APK": 89.7,
                     "NME": 0.051, "params_m": 42.3, "gflops": 81.3, "fps": 48.6},
    "yolo-pc": {"paper_name": "YOLO-PC", "bud1_box_AP50": 91.5, "bud2_box_AP50": 93.2,
                "box_AP50": 92.35, "pose_AP50": 89.7, "APK": 90.9, "NME": 0.047,
                "params_m": 64.94, "gflops": 115.2, "fps": 30.3},
}
PAPER_EPOCHS = 300
TABLE_4_ORDER = (KEYPOINT_RCNN, "yolov5s6-pose", "yolov7-w6-pose", "yolov8n-pose",
                 "yolo12n-pose", "yolo26n-pose", "yolo-pc")


# --- models ----------------------------------------------------------------------------


def base_name(name: str) -> str:
    """A yolopc preset without its scale suffix (``yolo-pc-n`` -> ``yolo-pc``); any other
    model's own name."""
    for suffix in SCALES:
        if suffix and name.endswith(suffix) and name[: -len(suffix)] in ABLATION:
            return name[: -len(suffix)]
    return name


def is_ours(name: str) -> bool:
    return base_name(name) in ABLATION


def check_model(name: str) -> str | None:
    """Why ``name`` cannot run here (a note for its row), or None when it can."""
    if name in NO_PACKAGE:
        return NO_PACKAGE[name]
    if not is_peer(name):
        return None
    offline_ultralytics()
    from ultralytics import YOLO

    try:
        YOLO(f"{name}.yaml", task="pose")
    except Exception as error:  # a YAML this Ultralytics does not ship
        return f"not run: YOLO('{name}.yaml') fails here ({type(error).__name__}: {error})"
    return None


def model_cost(name: str) -> dict[str, float]:
    """Parameters (M) and GFLOPs of one 640 x 640 image: 2 x multiply-accumulates counted by
    ``torch.utils.flop_counter``, as ``yolopc.models.summary`` counts them. Keypoint R-CNN's
    heads are counted for torchvision's 1000 proposals and 100 detections."""
    if is_ours(name):
        info = model_info(YOLOPose(preset(name)), COST_SIZE)
        return {"params_m": info["params"] / 1e6, "gflops": info["gflops"]}
    torch.manual_seed(0)
    if name == KEYPOINT_RCNN:
        model, inputs = (build_keypointrcnn(COST_SIZE, 0.0, 100).eval(),
                         [torch.rand(3, COST_SIZE, COST_SIZE)])
    else:
        model, inputs = peer_model(name), torch.zeros(1, 3, COST_SIZE, COST_SIZE)
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(inputs)
    return {"params_m": sum(p.numel() for p in model.parameters()) / 1e6,
            "gflops": round(counter.get_total_flops() / 1e9, 3)}


# --- runs ------------------------------------------------------------------------------


def run_keypointrcnn(data: Path, args: argparse.Namespace, runs: Path) -> dict[str, Any]:
    """Train Keypoint R-CNN from scratch and score its test predictions by ``yolopc val``
    through a COCO results file, as ``learning.run_peer`` scores Ultralytics."""
    folder = runs / "keypointrcnn"
    budget = {"epochs": args.epochs, "minutes": args.rcnn_minutes or args.minutes,
              "batch": args.rcnn_batch or args.batch}
    trained = train_keypointrcnn(data, folder, args.imgsz, budget["batch"], budget["epochs"],
                                 budget["minutes"], args.seed)
    results = folder / "test_predictions.json"
    results.write_text(json.dumps(coco_results(
        predict_keypointrcnn(trained["model"], data, "test"))))
    truth = load_dataset_yaml(data).coco_path("test")
    test = yolopc_val(["--gt", str(truth), "--predictions", str(results), "--data", str(data),
                       "--split", "test"], runs / "val" / KEYPOINT_RCNN)
    return {"label": KEYPOINT_RCNN, "model": KEYPOINT_RCNN, "peer": True, "overrides": {},
            "recipe": trained["recipe"], "budget": budget,
            "train_seconds": trained["train_seconds"],
            "weights": trained["weights"], "steps": trained["steps"],
            "skipped_steps": trained["skipped_steps"], "epochs": trained["epochs"],
            "test": test}


def train_row(name: str, seed: int, data: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One (model, seed) run: trained, scored on test, with its budget."""
    runs = args.work / "runs" / f"seed{seed}"
    run_args = argparse.Namespace(**vars(args), seed=seed)
    if name == KEYPOINT_RCNN:
        row = run_keypointrcnn(data, run_args, runs)
    elif is_peer(name):
        row = run_peer(name, data, run_args, runs)
    else:
        row = run_ours(name, name, {}, data, run_args, runs)
    torch.set_num_threads(args.threads)
    return {**row, "seed": seed, "kind": ("yolopc" if is_ours(name) else "torchvision"
                                          if name == KEYPOINT_RCNN else "ultralytics"),
            "epochs_run": len(row["epochs"]), "code": code_version()}


# --- tables ----------------------------------------------------------------------------


def metric_values(test: dict[str, Any]) -> dict[str, float | None]:
    """The ``COLUMNS`` of one run's ``yolopc val`` metrics (APs in %)."""
    per_class = test.get("per_class", {})

    def percent(value: float | None) -> float | None:
        return None if value is None or value < 0 else 100 * value

    return {"bud1_box_AP50": percent(per_class.get("Bud1", {}).get("box_AP50")),
            "bud2_box_AP50": percent(per_class.get("Bud2", {}).get("box_AP50")),
            "box_AP50": percent(test.get("box_AP50")), "pose_AP50": percent(test.get("pose_AP50")),
            "APK": test.get("APK"), "NME": test.get("NME")}


def spread(values: list[float | None]) -> dict[str, float] | None:
    """Mean, sample standard deviation (0 for one value), min and max of the known values."""
    known = [v for v in values if v is not None and v >= 0]
    if not known:
        return None
    return {"mean": float(np.mean(known)), "std": float(np.std(known, ddof=1))
            if len(known) > 1 else 0.0, "min": min(known), "max": max(known), "n": len(known)}


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Model -> its seeds, epochs run, mean train seconds and the spread of every column."""
    out: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r["model"] for r in rows):
        mine = sorted((r for r in rows if r["model"] == name), key=lambda r: r["seed"])
        values = [metric_values(r["test"]) for r in mine]
        out[name] = {"seeds": [r["seed"] for r in mine],
                     "epochs_run": [r["epochs_run"] for r in mine],
                     "train_seconds": float(np.mean([r["train_seconds"] for r in mine])),
                     **{key: spread([v[key] for v in values]) for key, _ in COLUMNS}}
    return out


def _number(value: float | None, key: str) -> str:
    if value is None:
        return "-"
    return f"{value:.{DIGITS.get(key, 1)}f}"


def _cell(stats: dict[str, float] | None, key: str) -> str:
    if stats is None:
        return "-"
    if stats["n"] == 1:
        return _number(stats["mean"], key)
    return (f"{_number(stats['mean'], key)} ± {_number(stats['std'], key)} "
            f"({_number(stats['min'], key)}-{_number(stats['max'], key)})")


DIGITS = {"NME": 3, "params_m": 2}
"""Decimals of a printed value (default 1)."""

HEAD = ["model", "seeds", *(title for _, title in COLUMNS), "params (M)", "GFLOPs",
        "epochs", "train s"]


def markdown_table(names: list[str], summary: dict[str, dict[str, Any]],
                   costs: dict[str, dict[str, float]], not_run: dict[str, str],
                   paper: dict[str, dict[str, Any]]) -> str:
    """One Markdown table: a row per model (mean ± std (min-max) over its seeds), each
    followed by the paper's row for it when there is one."""
    lines = ["| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
    for name in names:
        cost = costs.get(name, {})
        cost_cells = [_number(cost.get("params_m"), "params_m"),
                      _number(cost.get("gflops"), "gflops")]
        if name in summary:
            row = summary[name]
            fewest, most = min(row["epochs_run"]), max(row["epochs_run"])
            lines.append("| " + " | ".join(
                [name, " ".join(map(str, row["seeds"]))]
                + [_cell(row[key], key) for key, _ in COLUMNS] + cost_cells
                + [str(most) if fewest == most else f"{fewest}-{most}",
                   f"{row['train_seconds']:.0f}"]) + " |")
        else:
            note = not_run.get(name, "not run yet")
            lines.append("| " + " | ".join([name, note] + ["-"] * (len(HEAD) - 2)) + " |")
        theirs = paper.get(base_name(name))
        if theirs:
            title = f"paper: {theirs.get('paper_name', base_name(name))}"
            printed = [theirs[key] for key, _ in COLUMNS] + [theirs["params_m"], theirs["gflops"]]
            lines.append("| " + " | ".join(
                [f"*{title}*", ""] + ["-" if v is None else f"{v:g}" for v in printed]
                + [str(PAPER_EPOCHS), ""]) + " |")
    return "\n".join(lines)


def tables(document: dict[str, Any]) -> str:
    """Both tables of a results document, in Markdown, with a line on how they were made."""
    s = document["settings"]
    names = list(dict.fromkeys([r["model"] for r in document["rows"]]
                               + list(document["not_run"])))
    table_3 = sorted((n for n in names if is_ours(n)), key=lambda n: ABLATION.index(base_name(n)))
    table_4 = sorted((n for n in names if base_name(n) in TABLE_4_ORDER),
                     key=lambda n: TABLE_4_ORDER.index(base_name(n)))
    caps = sorted({r["budget"]["minutes"] for r in document["rows"] if "budget" in r
                   and r["budget"]["minutes"] and r["budget"]["minutes"] != s["minutes"]})
    budget = (f"about {s['minutes']:g} minutes a run" if s["minutes"] else
              f"{s['epochs']} epochs") + (
        f" (Keypoint R-CNN at most {', '.join(f'{c:g}' for c in caps)} minutes)" if caps else "")
    test = document["rows"][0]["test"] if document["rows"] else {}
    intro = (f"{s['data']}: test split, {test.get('images')} images / "
             f"{test.get('instances')} shoots; {budget} at {s['imgsz']} px, batch {s['batch']}, "
             f"{s['threads']} threads on {document['cpu']}; scored by yolopc val (OKS sigma "
             f"0.05). Cells: mean ± sample std (min-max) over the seeds; APs and APK in %; "
             f"params and GFLOPs of one 640 x 640 image; the paper's rows in italics "
             f"(300 epochs on a GPU; '-' where its table has no such value).")
    return (f"{intro}\n\n### Table 3: the ablation\n\n"
            + markdown_table(table_3, document["summary"], document["models"],
                             document["not_run"], PAPER_TABLE_3)
            + "\n\n### Table 4: the peers\n\n"
            + markdown_table(table_4, document["summary"], document["models"],
                             document["not_run"], PAPER_TABLE_4)
            + "\n\nThe paper's YOLOv8 row is YOLOv8x-pose; the nano is trained here. The paper's "
              "Table 3 has no NME and its Table 4 no box AP50 over both grades ('-'). Params "
              "and GFLOPs are of the networks as trained here (2 grades, 6 keypoint slots); "
              "Keypoint R-CNN's heads are counted for 1000 proposals and 100 detections.\n")


# --- report ----------------------------------------------------------------------------


def write_report(document: dict[str, Any], data: Path, folder: Path,
                 threads: int) -> dict[str, Any]:
    """``yolopc report`` of the best seed (test box AP50) of every yolopc model into
    ``folder``; returns the folder and the seed of each model."""
    best: dict[str, dict[str, Any]] = {}
    for row in document["rows"]:
        if row["kind"] == "yolopc" and Path(row["weights"]).is_file():
            held = best.get(row["model"])
            if held is None or row["test"]["box_AP50"] > held["test"]["box_AP50"]:
                best[row["model"]] = row
    if not best:
        raise SystemExit("--report: no yolopc checkpoint among the runs")
    command = [sys.executable, "-m", "yolopc.cli", "report", "--weights",
               *(r["weights"] for r in best.values()), "--data", str(data), "--split", "test",
               "--out", str(folder), "--threads", str(threads)]
    chosen = ", ".join(f"{name} seed {row['seed']}" for name, row in best.items())
    print(f"== report of {chosen}", flush=True)
    subprocess.run(command, check=True)
    return {"folder": str(folder), "seeds": {name: row["seed"] for name, row in best.items()}}


# --- main ------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a converted dataset.yaml (or --synth)")
    parser.add_argument("--synth", type=int, metavar="N",
                        help="make a synthetic dataset of N scenes in --work (reused)")
    parser.add_argument("--size", type=int, nargs=2, default=[640, 480], metavar=("W", "H"),
                        help="size of the synthetic scenes (default 640 480)")
    parser.add_argument("--scale", default=None if torch.cuda.is_available() else "n",
                        help="scale of the yolopc presets: n, s, m or '' (the paper's size; "
                             "the default with a GPU, n without)")
    parser.add_argument("--models", nargs="+", help="default: the ablation at --scale, "
                        f"{', '.join(ULTRALYTICS)}, {KEYPOINT_RCNN} and yolov5s6-pose")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--minutes", type=float, default=0.0,
                        help="train each model for about this long instead of --epochs")
    parser.add_argument("--rcnn-minutes", type=float, default=0.0,
                        help="stop Keypoint R-CNN after about this long (default --minutes)")
    parser.add_argument("--rcnn-batch", type=int, default=0,
                        help="Keypoint R-CNN's batch (default --batch)")
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--workers", type=int, default=0, help="loader workers, every trainer")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--work", type=Path, default=WORK / "paper_tables")
    parser.add_argument("--out", type=Path, default=RESULTS / "paper_tables.json")
    parser.add_argument("--resume", action="store_true",
                        help="keep the finished runs of --out and skip them; an interrupted "
                             "yolopc run continues from its last.pt")
    parser.add_argument("--append", action="store_true",
                        help="keep the runs of --out; run again the (model, seed) asked for")
    parser.add_argument("--report", action="store_true",
                        help="then write `yolopc report` of every yolopc model to WORK/report")
    args = parser.parse_args()
    if (args.data is None) == (args.synth is None):
        parser.error("give --data or --synth")
    scale = "" if args.scale is None else args.scale.strip()
    suffix = f"-{scale}" if scale else ""
    if suffix not in SCALES:
        parser.error(f"--scale {scale!r}: choose one of n, s, m or ''")
    models = args.models or ([b + suffix for b in ABLATION] + list(ULTRALYTICS)
                             + [KEYPOINT_RCNN, *NO_PACKAGE])
    unknown = [m for m in models if not (is_ours(m) or is_peer(m) or m == KEYPOINT_RCNN)]
    if unknown:
        parser.error(f"unknown models {unknown}")
    # Ultralytics would put a relative project folder under its own runs/
    args.work, args.out = args.work.resolve(), args.out.resolve()
    if args.minutes:
        args.epochs = 300  # the cap the time limit shortens, as in learning.py
    torch.set_num_threads(args.threads)
    data = (args.data.resolve() if args.data else
            synthetic_dataset(args.work / "data", args.synth, tuple(args.size), 0))
    if data.is_dir():
        data = data / "dataset.yaml"
    settings = {k: str(data) if k == "data" else getattr(args, k) for k in SETTINGS}

    document: dict[str, Any] = {"rows": [], "models": {}, "not_run": {}}
    if (args.resume or args.append) and args.out.exists():
        earlier = json.loads(args.out.read_text())
        differs = {k: (earlier["settings"].get(k), v) for k, v in settings.items()
                   if earlier["settings"].get(k) != v}
        if differs:
            parser.error(f"{args.out} was made with other settings: {differs}")
        document.update({k: earlier[k] for k in ("rows", "models", "not_run")})
    document.update({
        "settings": settings, "seeds": args.seeds, "split": "test", "cpu": cpu_name(),
        "torch": torch.__version__, "torchvision": package_version("torchvision"),
        "ultralytics": package_version("ultralytics"),
        "paper": {"table_3": PAPER_TABLE_3, "table_4": PAPER_TABLE_4, "epochs": PAPER_EPOCHS}})

    for name in models:
        note = check_model(name)
        if note:
            document["not_run"][name] = note
            print(f"== {name}: {note}", flush=True)
            continue
        document["not_run"].pop(name, None)
        if name not in document["models"]:
            document["models"][name] = model_cost(name)

    def save() -> None:
        document["summary"] = summarise(document["rows"])
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(document, indent=1))

    for seed in args.seeds:
        for name in models:
            done = any((r["model"], r["seed"]) == (name, seed) for r in document["rows"])
            if name in document["not_run"] or (args.resume and done):
                continue
            print(f"== training {name} seed {seed}", flush=True)
            row = train_row(name, seed, data, args)
            document["rows"] = [r for r in document["rows"]
                                if (r["model"], r["seed"]) != (name, seed)] + [row]
            values = metric_values(row["test"])
            print(f"== {name} seed {seed}: {row['train_seconds']:.0f} s, {row['epochs_run']} "
                  f"epochs; test " + ", ".join(f"{title} {_number(values[key], key)}"
                                               for key, title in COLUMNS), flush=True)
            save()
    save()
    text = tables(document)
    markdown = args.out.with_suffix(".md")
    markdown.write_text("# The paper's tables, measured\n\n" + text)
    print("\n" + text)
    print(f"wrote {args.out} and {markdown}")
    if args.report:
        document["report"] = write_report(document, data, args.work / "report", args.threads)
        save()


if __name__ == "__main__":
    main()
