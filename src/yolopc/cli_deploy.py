"""The deployment subcommands of ``yolopc``: ``predict``, ``export`` and ``serve``.

``predict --backend onnx`` imports no torch: a robot computer needs only numpy, OpenCV and
onnxruntime to run an exported model.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# --- predict -----------------------------------------------------------------------


def add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="find, grade and pose tea shoots in images or videos")
    p.add_argument("sources", nargs="+", help="image or video files, folders, globs")
    p.add_argument("--weights", type=Path, required=True, help="best.pt, or an exported .onnx")
    p.add_argument("--conf", type=float, default=0.25, help="lowest shoot confidence (0.25)")
    p.add_argument("--iou", type=float, default=0.45, help="NMS IoU per class (0.45)")
    p.add_argument("--kpt-conf", type=float, default=0.5,
                   help="keypoints below it count as missing for the pose (0.5)")
    p.add_argument("--max-det", type=int, default=300)
    p.add_argument("--imgsz", type=int, help="input size (default: the model's)")
    p.add_argument("--batch", type=int, default=8, help="images per forward pass (8)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or 0 (torch backend)")
    p.add_argument("--threads", type=int, help="CPU threads of the runtime")
    p.add_argument("--backend", choices=("torch", "onnx"), help="default: from the file suffix")
    p.add_argument("--save-json", action="store_true", help="a JSON per image (.jsonl per video)")
    p.add_argument("--save-img", action="store_true", help="annotated images")
    p.add_argument("--save-labelme", action="store_true",
                   help="a Labelme JSON next to each image, to correct in Labelme")
    p.add_argument("--project", default="runs/predict", help="output root (runs/predict)")
    p.add_argument("--name", default="exp", help="run name; exp2, exp3... when it exists")
    p.add_argument("--depth", type=Path, help="folder of depth maps NAME_depth.png (mm)")
    p.add_argument("--camera", type=Path, help="camera.json with fx, fy, cx, cy (with --depth)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no per-image lines")
    p.set_defaults(func=run_predict)


def run_predict(args: argparse.Namespace) -> int:
    from yolopc.config import numbered_folder
    from yolopc.inference.predictor import Predictor, load_backend, read_camera
    from yolopc.inference.sources import count_frames, expand_sources
    from yolopc.inference.writer import PredictionWriter
    from yolopc.progress import progress_bar

    if (args.depth is None) != (args.camera is None):
        raise ValueError("--depth and --camera go together")
    camera = read_camera(args.camera) if args.camera else None
    backend = load_backend(args.weights, args.backend or "auto", args.device, args.threads)
    if args.imgsz and args.imgsz != backend.imgsz:
        if not backend.dynamic:
            raise ValueError(f"{args.weights}: a static ONNX model runs at {backend.imgsz} px "
                             "only; export it with --dynamic or drop --imgsz")
        if args.imgsz % 64:
            raise ValueError(f"imgsz {args.imgsz}: must be a multiple of 64")
        backend.imgsz = args.imgsz
    predictor = Predictor(backend, args.conf, args.iou, args.kpt_conf, args.max_det, args.batch,
                          keep_images=args.save_img)
    items = expand_sources(args.sources)
    saving = args.save_json or args.save_img
    folder = numbered_folder(args.project, args.name) if saving else None
    failed: list[str] = []
    shoots = frames = 0
    with PredictionWriter(folder or Path(args.project), args.save_json, args.save_img,
                          args.save_labelme) as writer:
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
    return 1 if failed and not frames else 0


# --- export ------------------------------------------------------------------------


def add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a checkpoint to ONNX (decoded output, NMS outside)")
    p.add_argument("--weights", type=Path, required=True)
    p.add_argument("--format", default="onnx", choices=("onnx",))
    p.add_argument("--imgsz", type=int, help="input size (default: the checkpoint's)")
    p.add_argument("--dynamic", action="store_true", help="dynamic batch and image size")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--out", type=Path, help="output file (default: WEIGHTS with .onnx)")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from yolopc.api import YOLOPC

    model = YOLOPC.load(args.weights)
    path = model.export(args.format, args.out, args.imgsz, dynamic=args.dynamic,
                        opset=args.opset)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    return 0


# --- serve -------------------------------------------------------------------------


def add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="an HTTP prediction service (needs the serve extra)")
    p.add_argument("--weights", type=Path, required=True, help="best.pt, or an exported .onnx")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--backend", choices=("torch", "onnx"), help="default: from the file suffix")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, help="CPU threads of the runtime")
    p.add_argument("--conf", type=float, default=0.25, help="default shoot confidence")
    p.add_argument("--kpt-conf", type=float, default=0.5, help="default keypoint confidence")
    p.add_argument("--max-bytes", type=int, default=20 * 2**20,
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

    backend = load_backend(args.weights, args.backend or "auto", args.device, args.threads)
    app = create_app(backend, conf=args.conf, kpt_conf=args.kpt_conf, max_bytes=args.max_bytes,
                     model_name=str(args.weights))
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    return 0
