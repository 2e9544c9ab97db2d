"""The deployment subcommands of ``yolopc``: ``predict``, ``export`` and ``serve``.

``predict --backend onnx`` imports no torch: a robot computer needs only numpy, OpenCV,
Pillow (image headers) and onnxruntime to run an exported model.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

# --- argument types: a bad value is an argparse error naming the option ----------------


def frame_size(text: str) -> tuple[int, int]:
    """``640x480`` -> (640, 480)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    return width, height


def fraction(text: str) -> float:
    """A number from 0 to 1 (a confidence or an IoU)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise argparse.ArgumentTypeError(f"{text} is not within 0 and 1")
    return value


def whole(low: int, high: int | None = None):
    """An argparse type: a whole number from ``low`` (to ``high``)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < low or (high is not None and value > high):
            within = f"at least {low}" if high is None else f"within {low} and {high}"
            raise argparse.ArgumentTypeError(f"{value} must be {within}")
        return value
    parse.__name__ = "whole number"
    return parse


def input_size(text: str) -> int:
    """A network input side: a positive multiple of 64 pixels."""
    from yolopc import schema

    value = whole(schema.INPUT_MULTIPLE)(text)
    if schema.imgsz_problem(value):
        raise argparse.ArgumentTypeError(f"{value} is not a multiple of {schema.INPUT_MULTIPLE} "
                                         "(e.g. 320 or 640)")
    return value


positive = whole(1)

# --- predict -----------------------------------------------------------------------


def add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="find, grade and pose tea shoots in images or videos",
                       epilog="Exit status: 0 when every input was read, 1 when any could not "
                              "be (each is named on stderr; the others are still predicted), "
                              "2 for bad arguments.")
    add_predict_arguments(p, conf=0.25, project="runs/predict")
    p.set_defaults(func=run_predict)  # `yolopc track` adds --track and its options


def add_predict_arguments(p: argparse.ArgumentParser, conf: float, project: str) -> None:
    """The options of ``predict``, which ``track`` shares (with its own --conf and --project
    defaults)."""
    p.add_argument("sources", nargs="+", help="image or video files, folders, globs")
    p.add_argument("--weights", type=Path, required=True, help="best.pt, or an exported .onnx")
    p.add_argument("--conf", type=fraction, default=conf,
                   help=f"lowest shoot confidence ({conf:g})")
    p.add_argument("--iou", type=fraction, default=0.45, help="NMS IoU (0.45)")
    add_nms_options(p)
    p.add_argument("--kpt-conf", type=fraction, default=0.5,
                   help="keypoints below it count as missing for the pose (0.5)")
    p.add_argument("--max-det", type=positive, default=300)
    p.add_argument("--imgsz", type=input_size, help="input size (default: the model's)")
    p.add_argument("--batch", type=positive, default=8, help="images per forward pass (8)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or 0 (torch backend)")
    p.add_argument("--threads", type=positive, help="CPU threads of the runtime")
    p.add_argument("--backend", choices=("torch", "onnx"), help="default: from the file suffix")
    _add_dtype(p)
    p.add_argument("--save-json", action="store_true", help="a JSON per image (.jsonl per video)")
    p.add_argument("--save-img", action="store_true", help="annotated images")
    p.add_argument("--save-labelme", action="store_true",
                   help="a Labelme JSON next to each image, to correct in Labelme")
    p.add_argument("--project", default=project, help=f"output root ({project})")
    p.add_argument("--name", default="exp", help="run name; exp2, exp3... when it exists")
    p.add_argument("--depth", type=Path, help="folder of depth maps NAME_depth.png (mm)")
    p.add_argument("--camera", type=Path, help="camera.json with fx, fy, cx, cy (with --depth)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no per-image lines")


def add_nms_options(p: argparse.ArgumentParser) -> None:
    """``--per-class-nms``, ``--fuse-keypoints`` and ``--tta``, shared by predict and val."""
    from yolopc.inference.postprocess import FUSE_KEYPOINTS

    p.add_argument("--per-class-nms", dest="agnostic", action="store_false",
                   help="NMS within each grade, as YOLOv7 (default: across grades, so a shoot "
                        "gets one grade)")
    p.add_argument("--fuse-keypoints", type=fraction, default=FUSE_KEYPOINTS, metavar="IOU",
                   help="each shoot's keypoints become the score-weighted mean of the "
                        f"candidates overlapping it by more than IOU (default {FUSE_KEYPOINTS}; "
                        "0: its own)")
    p.add_argument("--tta", action="store_true",
                   help="also predict on each image mirrored left to right (twice the network "
                        "time; with --fuse-keypoints both views vote on the keypoints)")


def _add_dtype(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dtype", choices=("auto", "fp32", "bf16", "fp16"), default="auto",
                   help="torch backend compute type; auto (default): bf16 on a CPU with AVX-512 "
                        "BF16 or AMX and fp16 on a GPU, only where timed faster than fp32")
    p.add_argument("--half", dest="dtype", action="store_const", const="half",
                   help="the device's half type: bf16 on a CPU, fp16 on a GPU")


def predictor_from_args(args: argparse.Namespace, keep_images: bool):
    """The backend and :class:`Predictor` that predict's (and track's) options describe."""
    from yolopc.inference.predictor import Predictor, load_backend, set_input_size

    backend = load_backend(args.weights, args.backend or "auto", args.device, args.threads,
                           args.dtype)
    if not args.quiet and getattr(backend, "dtype_timings", None):
        timings = ", ".join(f"{k} {v:.1f} ms" for k, v in backend.dtype_timings.items())
        print(f"dtype auto: {backend.dtype} ({timings} per {backend.imgsz} px image)")
    set_input_size(backend, args.imgsz, args.weights)
    if args.tta:
        from yolopc.inference.tta import FlipAugmented

        backend = FlipAugmented(backend)
    return Predictor(backend, args.conf, args.iou, args.kpt_conf, args.max_det, args.batch,
                     keep_images=keep_images, agnostic=args.agnostic,
                     fuse_keypoints=args.fuse_keypoints)


def run_predict(args: argparse.Namespace) -> int:
    from yolopc.config import numbered_folder
    from yolopc.data.depth_maps import read_camera
    from yolopc.inference.sources import count_frames, expand_sources
    from yolopc.inference.writer import PredictionWriter
    from yolopc.progress import progress_bar

    if (args.depth is None) != (args.camera is None):
        raise ValueError("--depth and --camera go together")
    camera = read_camera(args.camera) if args.camera else None
    save_video = getattr(args, "save_video", False)  # with `yolopc track`'s options
    predictor = predictor_from_args(args, keep_images=args.save_img or save_video)
    items = expand_sources(args.sources)
    saving = args.save_json or args.save_img or save_video
    folder = numbered_folder(args.project, args.name) if saving else None
    failed: list[str] = []
    shoots = frames = 0
    with PredictionWriter(folder or Path(args.project), args.save_json, args.save_img,
                          args.save_labelme, save_video, getattr(args, "fps", None) or 30.0
                          ) as writer:
        bar = progress_bar(total=count_frames(items), enabled=not args.quiet,
                           desc="predicting", unit="img", dynamic_ncols=True)
        for result in predictor.stream(items, depth=args.depth, camera=camera,
                                       on_error=lambda frame: failed.append(frame.error)):
            writer.write(result)
            frames, shoots = frames + 1, shoots + len(result)
            bar.update(1)
            if not args.quiet and len(items) <= 20 and result.frame is None:
                bud2 = int((result.classes == 1).sum())
                bar.write(f"{result.image}: {len(result)} shoots "
                          f"({len(result) - bud2} Bud1, {bud2} Bud2)")
        bar.close()
    print(f"{frames} images, {shoots} shoots")
    if folder is not None:
        print(f"results in {folder}")
    if args.save_labelme:
        labelme = [p for p in writer.written if p.suffix == ".json" and folder not in p.parents]
        print(f"{len(labelme)} Labelme files written next to their images")
    for path, reason in writer.skipped:
        print(f"skipped {path}: {reason}", file=sys.stderr)
    for error in failed:
        print(f"not read: {error}", file=sys.stderr)
    return 1 if failed else 0


# --- export ------------------------------------------------------------------------


def add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a checkpoint to ONNX (decoded output, NMS outside)")
    p.add_argument("--weights", type=Path, required=True)
    p.add_argument("--format", default="onnx", choices=("onnx",))
    p.add_argument("--imgsz", type=input_size, help="input size (default: the checkpoint's)")
    p.add_argument("--dynamic", action="store_true", help="dynamic batch and image size")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--out", type=Path, help="output file (default: WEIGHTS with .onnx)")
    p.add_argument("--int8", action="store_true",
                   help="also write an int8 model (NAME.int8.onnx), calibrated on --data")
    p.add_argument("--data", help="dataset.yaml (or its folder) for the int8 calibration images")
    p.add_argument("--calib-images", type=positive, default=64,
                   help="calibration images, spread over the split (default 64)")
    p.add_argument("--calib-split", default="train", choices=("train", "val", "test"),
                   help="split of --data to calibrate on (default train)")
    p.add_argument("--calib-method", default="entropy",
                   choices=("entropy", "percentile", "minmax"),
                   help="activation ranges from the calibration images (default entropy)")
    p.add_argument("--int8-full-range", action="store_true",
                   help="8-bit int8 weights, for CPUs with VNNI or ARM (default: 7-bit, which x86 "
                        "CPUs without VNNI need to multiply without saturating)")
    p.add_argument("--int8-float", nargs="+", metavar="MODULE",
                   help="network modules the int8 model keeps float besides the head (default: "
                        "neck; none for none), e.g. neck backbone.stem backbone.stages.0")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from yolopc.api import YOLOPC

    if args.int8 and not args.data:
        raise ValueError("--int8 needs --data: a dataset whose images calibrate the int8 ranges")
    if (args.data or args.int8_full_range or args.int8_float) and not args.int8:
        raise ValueError("--data, --int8-full-range and --int8-float are for the int8 model; "
                         "add --int8")
    if args.int8:  # before anything is written
        from yolopc.data.formats import load_dataset_yaml

        info = load_dataset_yaml(Path(args.data))
        if not info.splits.get(args.calib_split):
            raise ValueError(f"{args.data}: no {args.calib_split} split to calibrate with")
    model = YOLOPC.load(args.weights)
    path = model.export(args.format, args.out, args.imgsz, dynamic=args.dynamic,
                        opset=args.opset)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    if args.int8:
        from yolopc.export.quantize import float_modules_from_words, quantize_onnx

        quantized = quantize_onnx(path, args.data, images=args.calib_images,
                                  split=args.calib_split, method=args.calib_method,
                                  reduce_range=not args.int8_full_range,
                                  float_modules=float_modules_from_words(args.int8_float))
        print(f"wrote {quantized} ({quantized.stat().st_size / 2**20:.1f} MiB, int8, "
              f"{args.calib_images} calibration images from {args.calib_split}); its accuracy: "
              f"yolopc val --weights {quantized} --data {args.data} --split test")
    return 0


# --- serve -------------------------------------------------------------------------


def add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="an HTTP prediction service (needs the serve extra)")
    p.add_argument("--weights", type=Path, required=True, help="best.pt, or an exported .onnx")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=whole(0, 65535), default=8000)
    p.add_argument("--backend", choices=("torch", "onnx"), help="default: from the file suffix")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=positive, help="CPU threads of the runtime")
    _add_dtype(p)
    p.add_argument("--conf", type=fraction, default=0.25, help="default shoot confidence")
    p.add_argument("--kpt-conf", type=fraction, default=0.5, help="default keypoint confidence")
    p.add_argument("--max-bytes", type=positive, default=20 * 2**20,
                   help="largest upload accepted (default 20 MiB; larger gets 413)")
    p.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    try:
        import uvicorn

        from yolopc.serve.app import create_app
    except ImportError as error:
        raise ValueError(f"the HTTP service needs the serve extra: pip install "
                         f"'yolopc[serve]' ({error})") from None
    from yolopc.inference.predictor import load_backend

    backend = load_backend(args.weights, args.backend or "auto", args.device, args.threads,
                           args.dtype)
    app = create_app(backend, conf=args.conf, kpt_conf=args.kpt_conf, max_bytes=args.max_bytes,
                     model_name=str(args.weights))
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    return 0
