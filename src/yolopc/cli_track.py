"""``yolopc track``: shoots followed across video frames, one entry per shoot at its best view.

Takes predict's options (its ``--conf`` default is 0.1: the tracker continues tracks with weak
detections) and the tracker's; writes, under ``--project/--name``:

- ``tracks.json``: per sequence, every track with its voted grade, frames, best view, picking
  point and angles there (3D with ``--depth`` and ``--camera``), and the counts per grade
  (:mod:`yolopc.track.summary`);
- with ``--save-json``, ``NAME.jsonl``: a record per frame, each shoot with its ``track_id``;
- with ``--save-img`` / ``--save-video``, the drawn frames / an mp4, each shoot labelled ``#id``.
"""

from __future__ import annotations

import argparse
import json
import sys

from yolopc.cli_deploy import add_predict_arguments, fraction, positive, run_predict


def add_track(sub: argparse._SubParsersAction) -> None:
    """``yolopc track``, and ``--track`` (with the tracker's options) on ``yolopc predict``,
    which must be added first."""
    p = sub.add_parser("track", help="follow tea shoots across video frames: one pick per shoot",
                       epilog="Exit status: 0 when every frame was read, 1 when any could not be "
                              "(each is named on stderr and skipped; its tracks go on), 2 for "
                              "bad arguments.")
    add_predict_arguments(p, conf=0.1, project="runs/track")
    add_tracker_arguments(p)
    p.set_defaults(func=run_track, track=True)
    predict = sub.choices["predict"]
    predict.add_argument("--track", action="store_true",
                         help="follow shoots across video frames: `yolopc track` with these "
                              "options")
    add_tracker_arguments(predict)
    predict.set_defaults(func=predict_or_track)


def predict_or_track(args: argparse.Namespace) -> int:
    """``yolopc predict``, or with ``--track`` ``yolopc track``."""
    return run_track(args) if args.track else run_predict(args)


def add_tracker_arguments(p: argparse.ArgumentParser) -> None:
    """The tracker's options (shared by ``track`` and ``predict --track``)."""
    from yolopc.track.summary import MIN_TRACK_FRAMES
    from yolopc.track.tracker import TRACKERS, TrackerOptions

    d = TrackerOptions()
    p.add_argument("--tracker", choices=TRACKERS, default=d.tracker,
                   help=f"association method, from the trackers library (default {d.tracker})")
    p.add_argument("--fps", type=float, help="frame rate (default: the video's own; 30 for "
                                             "folders of frames)")
    p.add_argument("--lost-frames", type=positive, default=d.lost_frames,
                   help=f"frames (at 30 fps) a track survives unseen (default {d.lost_frames})")
    p.add_argument("--min-frames", type=positive, default=d.min_frames,
                   help=f"detections in a row before a track gets an id (default {d.min_frames})")
    p.add_argument("--match-iou", type=fraction, default=d.match_iou,
                   help=f"lowest IoU to continue a track (default {d.match_iou:g})")
    p.add_argument("--new-track-conf", type=fraction, default=d.new_track_conf,
                   help=f"lowest confidence that starts a track (default {d.new_track_conf:g})")
    p.add_argument("--high-conf", type=fraction, default=d.high_conf,
                   help=f"ByteTrack's first-stage confidence (default {d.high_conf:g})")
    p.add_argument("--smooth", type=fraction, default=d.smooth,
                   help="weight of the newest frame in each track's keypoint average (default "
                        f"{d.smooth:g}; 1: no smoothing)")
    p.add_argument("--count-frames", type=positive, default=MIN_TRACK_FRAMES,
                   help="frames a track needs to be counted (default "
                        f"{MIN_TRACK_FRAMES})")
    p.add_argument("--save-video", action="store_true", help="the drawn frames as NAME.mp4")


def tracker_options(args: argparse.Namespace):
    """:class:`TrackerOptions` from parsed arguments (``predict --track`` has their defaults)."""
    from yolopc.track.tracker import TrackerOptions

    d = TrackerOptions()
    if args.smooth == 0:
        raise ValueError("--smooth must be above 0 (1: no smoothing)")
    return TrackerOptions(tracker=args.tracker, frame_rate=args.fps,
                          lost_frames=args.lost_frames, min_frames=args.min_frames,
                          match_iou=args.match_iou, high_conf=args.high_conf,
                          new_track_conf=args.new_track_conf, smooth=args.smooth,
                          kpt_conf=getattr(args, "kpt_conf", d.kpt_conf))


def run_track(args: argparse.Namespace) -> int:
    from yolopc.cli_deploy import predictor_from_args
    from yolopc.config import numbered_folder
    from yolopc.data.depth_maps import read_camera
    from yolopc.inference.sources import count_frames, expand_sources
    from yolopc.inference.writer import PredictionWriter
    from yolopc.progress import progress_bar
    from yolopc.track.run import TrackRun

    if (args.depth is None) != (args.camera is None):
        raise ValueError("--depth and --camera go together")
    if args.save_labelme:
        raise ValueError("--save-labelme is for single images; track writes tracks.json")
    options = tracker_options(args)
    camera = read_camera(args.camera) if args.camera else None
    items = expand_sources(args.sources)
    predictor = predictor_from_args(args, keep_images=args.save_img or args.save_video)
    run = TrackRun(predictor, options, min_frames=args.count_frames)
    folder = numbered_folder(args.project, args.name)
    failed: list[str] = []
    frames = 0
    with PredictionWriter(folder, args.save_json, args.save_img, save_video=args.save_video,
                          fps=args.fps or 30.0) as writer:
        bar = progress_bar(total=count_frames(items), enabled=not args.quiet, desc="tracking",
                           unit="frame", dynamic_ncols=True)
        for result in run.stream(items, depth=args.depth, camera=camera,
                                 on_error=lambda frame: failed.append(frame.error)):
            writer.write(result, sequence=run.sequence)
            frames += 1
            bar.update(1)
        bar.close()
    document = run.document()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "tracks.json"
    path.write_text(json.dumps(document, indent=1))
    counts = ", ".join(f"{n} {grade}" for grade, n in document["counts"].items())
    print(f"{frames} frames, {document['shoots']} shoots ({counts}) in "
          f"{len(document['sequences'])} sequence(s); "
          f"tracking {1000 * run.track_seconds / max(frames, 1):.2f} ms a frame")
    print(f"results in {folder} (tracks.json)")
    for error in failed:
        print(f"not read: {error}", file=sys.stderr)
    return 1 if failed else 0
