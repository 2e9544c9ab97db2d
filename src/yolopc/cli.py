"""The ``yolopc`` command line: thin wrappers that parse, call the library and print."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from yolopc import __version__, schema
from yolopc.cli_deploy import (
    add_export,
    add_nms_options,
    add_predict,
    add_serve,
    fraction,
    frame_size,
    input_size,
    positive,
    whole,
)
from yolopc.cli_report import add_report
from yolopc.cli_synth import add_synth
from yolopc.cli_track import add_track
from yolopc.demo_options import START_WEIGHTS, DemoOptions


def _sigmas(text: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) == 1:
        values = values * schema.NUM_KEYPOINTS
    if len(values) != schema.NUM_KEYPOINTS:
        raise argparse.ArgumentTypeError("give one sigma or six, comma-separated")
    return values


# --- convert -----------------------------------------------------------------------


def add_convert(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("convert", help="convert a folder of Labelme files into a dataset")
    p.add_argument("src", type=Path, help="folder of Labelme JSON files (searched recursively)")
    p.add_argument("dst", type=Path, help="dataset folder to write")
    test = p.add_mutually_exclusive_group()
    test.add_argument("--test-count", type=int, help="hold out N original images for test")
    test.add_argument("--test-ratio", type=float,
                      help="hold out this fraction for test (default 0.125: 100 of 800)")
    p.add_argument("--val-ratio", type=float, default=0.1,
                   help="fraction of the rest for val (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    p.add_argument("--map", action="append", metavar="FROM=TO", default=[],
                   help="map a label, e.g. --map budtop=Bud_top (repeatable)")
    p.add_argument("--strict", action="store_true",
                   help="any problem is an error: exit 2 and write nothing")
    p.add_argument("--box-from", choices=("keypoints",),
                   help="make boxes from points that no rectangle claims (crop data sets)")
    p.add_argument("--box-margin", type=float, default=0.1,
                   help="margin of a box made from keypoints, in box sizes (default 0.1)")
    p.add_argument("--default-class", default="auto", choices=("auto", *schema.CLASS_NAMES),
                   help="class of a box made from keypoints (auto: Bud2 if it has leaf2 points)")
    p.add_argument("--group-pattern", metavar="REGEX",
                   help="files whose stems give the same first capture group share a split")
    p.add_argument("--eval-oks-sigmas", type=_sigmas, default=schema.DEFAULT_EVAL_OKS_SIGMAS,
                   help="OKS sigmas for judging: one value or six (default 0.05)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.set_defaults(func=run_convert)


def run_convert(args: argparse.Namespace) -> int:
    from yolopc.data.convert import ConvertOptions, convert_labelme, format_report
    from yolopc.data.labels import parse_label_map

    options = ConvertOptions(
        test_count=args.test_count, test_ratio=args.test_ratio, val_ratio=args.val_ratio,
        seed=args.seed, label_map=parse_label_map(args.map), strict=args.strict,
        box_from=args.box_from, box_margin=args.box_margin, default_class=args.default_class,
        group_pattern=args.group_pattern, eval_oks_sigmas=args.eval_oks_sigmas,
        overwrite=args.overwrite)
    report = convert_labelme(args.src, args.dst, options)
    print(format_report(report))
    if report.empty_reason:
        print(f"error: {args.src}: no shoot was kept, nothing written. {report.empty_reason}",
              file=sys.stderr)
        return 1
    return 2 if args.strict and report.problems else 0


# --- augment -----------------------------------------------------------------------


def add_augment(sub: argparse._SubParsersAction) -> None:
    from yolopc.data.augment import METHODS

    p = sub.add_parser("augment", help="grow the train split offline (the paper's six methods)")
    p.add_argument("data", type=Path, help="dataset folder or its dataset.yaml")
    p.add_argument("--target", type=positive, required=True,
                   help="number of training images afterwards, originals included")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=None,
                   help="methods in equal shares (default: all six)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rotate-limit", type=float, default=30.0,
                   help="largest rotation in degrees (default 30)")
    p.set_defaults(func=run_augment)


def run_augment(args: argparse.Namespace) -> int:
    from yolopc.data.augment import augment_dataset, format_augment_report

    root = args.data.parent if args.data.suffix in (".yaml", ".yml") else args.data
    report = augment_dataset(root, args.target, methods=args.methods, seed=args.seed,
                             rotate_limit=args.rotate_limit, progress=True)
    print(format_augment_report(report))
    return 0


# --- analyze -----------------------------------------------------------------------


def add_analyze(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="summaries and pictures of a dataset")
    what = p.add_subparsers(dest="what", required=True)
    d = what.add_parser("dataset", help="counts per class, split, lighting and occlusion; "
                                        "a grid of labelled samples")
    d.add_argument("data", type=Path, help="dataset folder or its dataset.yaml")
    d.add_argument("--out", type=Path, default=None, help="folder for the pictures "
                                                          "(default DATASET/analysis)")
    d.add_argument("--split", default=None, help="split to draw (default: train)")
    d.add_argument("--samples", type=positive, default=16, help="images in the grid (default 16)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.set_defaults(func=run_analyze_dataset)
    a = what.add_parser("assignment", help="draw and check the assigned cells and decoded "
                                           "targets of one augmented training batch")
    a.add_argument("data", nargs="+", metavar="DATA [key=value ...]",
                   help="dataset folder or its dataset.yaml, then training settings, e.g. "
                        "assigner=simota mosaic=0")
    a.add_argument("--model", default="yolo-pc-n", help="preset (default yolo-pc-n)")
    a.add_argument("--imgsz", type=input_size, default=640)
    a.add_argument("--images", type=positive, default=4, help="images in the batch (default 4)")
    a.add_argument("--out", type=Path, default=None,
                   help="picture to write (default DATASET/analysis/assignment.jpg)")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--json", action="store_true", help="print the report as JSON")
    a.set_defaults(func=run_analyze_assignment)


def run_analyze_dataset(args: argparse.Namespace) -> int:
    from yolopc.data.analyze import analyze_dataset, format_summary

    summary = analyze_dataset(args.data, out_dir=args.out, split=args.split,
                              samples=args.samples, seed=args.seed)
    print(json.dumps(summary, indent=1, default=str) if args.json else format_summary(summary))
    return 0


def run_analyze_assignment(args: argparse.Namespace) -> int:
    from yolopc.config import TrainConfig
    from yolopc.viz.assignment import analyze_assignment

    data, overrides = Path(args.data[0]), args.data[1:]
    root = data.parent if data.suffix in (".yaml", ".yml") else data
    config = TrainConfig(model=args.model, imgsz=args.imgsz, seed=args.seed).with_overrides(
        overrides)
    out = args.out or root / "analysis" / "assignment.jpg"
    report = analyze_assignment(root, out, config, args.images)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(report["anchors"])
    print(f"assigner {report['assigner']}: {report['targets']} targets; positives per target "
          + ", ".join(f"{k.removeprefix('pos/')} {v:.1f}"
                      for k, v in report["positives_per_target"].items()))
    for level, check in enumerate(report["levels"]):
        print(f"  level {level}: {check['assigned']} assigned, {check['unreachable']} out of "
              f"reach, decoded targets off by at most {check['box_error_px']:.2g} px (boxes) "
              f"and {check['keypoint_error_px']:.2g} px (keypoints)")
    print(f"picture: {report['picture']}")
    return 0


# --- train and val ---------------------------------------------------------------


def add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model on a dataset",
                       description="Train; any TrainConfig field can be set as key=value "
                                   "(e.g. lr0=0.005 mosaic=0 optimizer=AdamW).")
    p.add_argument("--data", help="dataset.yaml (or its folder)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--model", help="preset to train from scratch (yolo-pc-n, yolo-pc-s, ...)")
    which.add_argument("--weights", help=f"checkpoint to start from, a shipped name, or none: "
                                         f"scratch (default {START_WEIGHTS}, shipped)")
    p.add_argument("--config", type=Path, help="a YAML file of training settings")
    p.add_argument("--epochs", type=int)
    p.add_argument("--imgsz", type=int)
    p.add_argument("--batch", type=int)
    p.add_argument("--device", help="cpu, cuda, or GPU indices such as 0,1")
    p.add_argument("--workers", type=int)
    p.add_argument("--name", help="run name (runs/train/NAME)")
    p.add_argument("--project", help="folder of runs (default runs/train)")
    p.add_argument("--resume", nargs="?", const=True, default=False, metavar="LAST_PT",
                   help="resume runs/train/NAME (or the given last.pt)")
    p.add_argument("--patience", type=int, help="stop after this many epochs without gain")
    p.add_argument("--seed", type=int)
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from yolopc.config import TrainConfig
    from yolopc.engine.fit import fit

    config = TrainConfig.load(args.config) if args.config else TrainConfig()
    given = {k: getattr(args, k) for k in ("data", "model", "weights", "epochs", "imgsz",
                                           "batch", "device", "workers", "name", "project",
                                           "patience", "seed")
             if getattr(args, k) is not None}
    config = config.with_overrides(given).with_overrides(args.overrides)
    if args.resume:
        config = dataclasses.replace(config, resume=args.resume)
    elif not config.data:
        raise ValueError("--data is required (a dataset.yaml written by yolopc convert)")
    elif not names_a_start(args):
        config = dataclasses.replace(config, weights=START_WEIGHTS)
        print(f"starting from the shipped weights {START_WEIGHTS} (--weights none, or --model "
              f"PRESET: from scratch)")
    run = fit(config)
    print(f"run folder: {run}  (weights/best.pt, results.csv, results.png)")
    return 0


def names_a_start(args: argparse.Namespace) -> bool:
    """Whether ``--model``, ``--weights``, a ``model=`` / ``weights=`` setting or the
    ``--config`` file (a run's config.yaml among them) says what training starts from."""
    from yolopc.config import parse_overrides

    keys = set(parse_overrides(args.overrides))
    if args.config:
        import yaml

        keys |= set(yaml.safe_load(Path(args.config).read_text()) or {})
    return args.model is not None or args.weights is not None or bool(keys & {"model", "weights"})


def add_val(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("val", help="box and pose metrics of a model, or of a COCO results file")
    p.add_argument("--weights", type=Path,
                   help="checkpoint (.pt) or exported model (.onnx, float or int8) to evaluate")
    p.add_argument("--data", help="dataset.yaml (or its folder); with --gt and --predictions, "
                                  "the dataset whose split's depth maps give the mm")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--imgsz", type=input_size, help="input size (default: the checkpoint's)")
    p.add_argument("--batch", type=positive, default=16)
    p.add_argument("--device", default="cpu")
    p.add_argument("--workers", type=whole(0), default=0)
    p.add_argument("--threads", type=positive, help="CPU threads of the runtime")
    p.add_argument("--dtype", choices=("fp32", "bf16", "fp16"), default=None,
                   help="evaluate a checkpoint as `yolopc predict --dtype` runs it (fused, in "
                        "this compute type); default: the training-time evaluation in fp32")
    p.add_argument("--conf", type=fraction, default=0.001)
    p.add_argument("--iou", type=fraction, default=0.65)
    add_nms_options(p)
    p.add_argument("--gt", type=Path, help="COCO keypoints ground truth (with --predictions)")
    p.add_argument("--predictions", type=Path, help="COCO results file of any model")
    p.add_argument("--depth", type=Path,
                   help="folder of the split's depth maps (NAME_depth.png in mm, or .npy), for "
                        "the picking point's error in mm (default: the dataset's depth/SPLIT/; "
                        "with --gt and --predictions: --data's, or give it and --camera)")
    p.add_argument("--camera", type=Path,
                   help="camera intrinsics JSON of the depth maps (default: the dataset's "
                        "camera.json)")
    p.add_argument("--sigmas", type=_sigmas, default=None,
                   help="OKS sigmas: one value or six (default: the dataset's, else 0.05)")
    p.add_argument("--project", default="runs/val")
    p.add_argument("--name", default="exp")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run_val)


def run_val(args: argparse.Namespace) -> int:
    from yolopc.metrics.breakdown import format_metrics

    if args.gt or args.predictions:
        if not (args.gt and args.predictions):
            raise ValueError("--gt and --predictions go together")
        depth = None
        if args.data or args.depth or args.camera:  # the depth maps of --data's split, or these
            from yolopc.data.formats import load_dataset_yaml
            from yolopc.engine.evaluate import split_depth_maps

            info = load_dataset_yaml(args.data) if args.data else None
            depth = split_depth_maps(info, args.split, args.depth, args.camera)
        from yolopc.metrics.coco_files import evaluate_coco_files

        metrics = evaluate_coco_files(args.gt, args.predictions, sigmas=args.sigmas, depth=depth)
    else:
        if not (args.weights and args.data):
            raise ValueError("give --weights and --data (or --gt and --predictions)")
        if args.threads:
            import torch

            torch.set_num_threads(args.threads)
        if args.weights.suffix.lower() == ".onnx" or args.dtype or args.tta:
            from yolopc.engine.evaluate import evaluate_deployed

            metrics = evaluate_deployed(args.weights, args.data, args.split, args.imgsz,
                                        args.batch, args.device, args.workers, args.conf,
                                        args.iou, threads=args.threads,
                                        dtype=args.dtype or "fp32", progress=not args.json,
                                        depth=args.depth, camera=args.camera,
                                        agnostic=args.agnostic,
                                        fuse_keypoints=args.fuse_keypoints, tta=args.tta)
        else:
            from yolopc.api import YOLOPC

            model = YOLOPC.load(args.weights)
            metrics = model.val(args.data, args.split, args.imgsz, args.batch, args.device,
                                args.workers, args.conf, args.iou, progress=not args.json,
                                depth=args.depth, camera=args.camera, agnostic=args.agnostic,
                                fuse_keypoints=args.fuse_keypoints)
    from yolopc.config import numbered_folder

    folder = numbered_folder(args.project, args.name)
    folder.mkdir(parents=True, exist_ok=True)
    from yolopc.metrics import metrics_for_json

    (folder / "metrics.json").write_text(json.dumps(metrics_for_json(metrics), indent=1))
    if args.json:
        print(json.dumps(metrics_for_json(metrics)))
    else:
        print(format_metrics(metrics))
        print(f"\nmetrics written to {folder / 'metrics.json'}")
    return 0


# --- info --------------------------------------------------------------------------


def add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="parameters, GFLOPs, layer groups and output shapes")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--model", help="a preset, e.g. yolo-pc-n (see --list)")
    which.add_argument("--weights", type=Path, help="a checkpoint written by yolopc")
    which.add_argument("--list", action="store_true", help="list the presets")
    p.add_argument("--imgsz", type=input_size, default=640, help="input size (default 640)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_info)


def run_info(args: argparse.Namespace) -> int:
    from yolopc.api import YOLOPC
    from yolopc.models.summary import format_info
    from yolopc.models.yolo_pose import preset_names

    if args.list:
        print("\n".join(preset_names()))
        return 0
    model = YOLOPC.load(args.weights) if args.weights else YOLOPC.from_preset(args.model)
    info = model.info(args.imgsz)
    print(json.dumps(info) if args.json else format_info(info))
    return 0


# --- demo --------------------------------------------------------------------------


def add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on synthetic scenes: data, training, "
                       "evaluation, prediction")
    d = DemoOptions()
    p.add_argument("--out", type=Path, default=d.out, help=f"working folder (default {d.out})")
    p.add_argument("--minutes", type=float, default=d.minutes,
                   help=f"training budget (default {d.minutes:g})")
    p.add_argument("--images", type=positive, default=d.images,
                   help=f"synthetic photos (default {d.images}; 12.5%% of them are the test "
                   "split)")
    p.add_argument("--size", type=frame_size, default=d.size,
                   help=f"WxH (default {d.size[0]}x{d.size[1]})")
    p.add_argument("--imgsz", type=input_size, default=d.imgsz,
                   help=f"network input (default {d.imgsz})")
    p.add_argument("--batch", type=positive, default=d.batch,
                   help=f"batch, not accumulated (default {d.batch}: twice the steps of 16 in "
                   "the budget)")
    p.add_argument("--difficulty", choices=("easy", "normal", "hard"), default=d.difficulty)
    p.add_argument("--workers", type=int, default=d.workers,
                   help="loader processes (default -1: none on 2 or fewer cores, else half)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--weights", default=d.weights,
                   help=f"weights training starts from (default {d.weights}, shipped with "
                        "yolopc; none: from scratch)")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from yolopc.demo import run_demo as demo

    demo(DemoOptions(out=args.out, minutes=args.minutes, images=args.images, size=args.size,
                     imgsz=args.imgsz, batch=args.batch, difficulty=args.difficulty,
                     workers=args.workers, seed=args.seed, weights=args.weights))
    return 0


# --- main --------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="yolopc", description="YOLO-PC: tea shoot detection, grading and pose estimation")
    parser.add_argument("--version", action="version", version=f"yolopc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (add_synth, add_convert, add_augment, add_analyze, add_train, add_val,
                add_predict, add_track, add_export, add_serve, add_info, add_report,
                add_demo):
        add(sub)
    return parser


DEBUG_VARIABLE = "YOLOPC_DEBUG"
"""Set (to anything but empty or 0), an unexpected error shows its Python traceback."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``yolopc`` console script. Errors in the input exit 2 with a one-line
    message, Ctrl-C exits 130, and an unexpected error exits 1 with its type and message (its
    traceback with ``YOLOPC_DEBUG=1``)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (OSError, ValueError, KeyError) as error:
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        print(f"yolopc {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"yolopc {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # a bug, not the user's input: short, with a way to see more
        if os.environ.get(DEBUG_VARIABLE, "0") not in ("", "0"):
            raise
        print(f"yolopc {args.command}: unexpected error: {type(error).__name__}: {error} "
              f"(run with {DEBUG_VARIABLE}=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
