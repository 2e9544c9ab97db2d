"""``yolopc synth``: synthetic labelled tea scenes, and synthetic row videos (``--video``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from yolopc.cli_deploy import fraction, frame_size, positive


def add_synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate synthetic labelled tea scenes (Labelme format), "
                                     "or with --video a row video with true identities")
    p.add_argument("out", type=Path, help="output folder")
    p.add_argument("--images", type=positive, default=16, help="number of images (default 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=frame_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--difficulty", choices=("easy", "normal", "hard"), default="normal")
    p.add_argument("--embed-images", action="store_true",
                   help="store the image in each JSON's imageData, as Labelme does by default")
    p.add_argument("--broad", action="store_true", help="each image its own difficulty, camera "
                   "distance, tilt, blur, noise and grade mix (for pretraining; docs/data.md)")
    video = p.add_argument_group("row video (--video; docs/data.md, Row videos)")
    video.add_argument("--video", action="store_true",
                       help="a camera panning along a bush: frames/, depth maps, truth.json")
    video.add_argument("--frames", type=positive, default=60, help="frames (default 60)")
    video.add_argument("--pan", type=float, default=8.0,
                       help="camera motion, px per frame (default 8; negative: right to left)")
    video.add_argument("--jitter", type=float, default=0.0, help="camera shake, px (std)")
    video.add_argument("--blur", type=float, default=0.0, help="largest blur sigma, px")
    video.add_argument("--brightness", type=fraction, default=0.0,
                       help="amplitude of a slow brightness change (gain 1 +- this)")
    video.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    video.add_argument("--mp4", action="store_true", help="also write the frames as row.mp4")
    p.set_defaults(func=run_synth)


def run_synth(args: argparse.Namespace) -> int:
    if args.video:
        from yolopc.data.synth_video import RowVideoOptions, make_row_video

        options = RowVideoOptions(frames=args.frames, size=args.size, pan_px=args.pan,
                                  jitter_px=args.jitter, blur=args.blur,
                                  brightness=args.brightness, fps=args.fps, seed=args.seed,
                                  difficulty=args.difficulty)
        summary = make_row_video(args.out, options, video=args.mp4, progress=True)
    else:
        from yolopc.data.synth import synthesize

        summary = synthesize(args.out, args.images, args.seed, args.size, args.difficulty,
                             args.embed_images, progress=True, broad=args.broad)
    print(json.dumps(summary, indent=1, default=str))
    return 0
