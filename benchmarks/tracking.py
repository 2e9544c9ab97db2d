"""Tracking along a tea row: identities, one pick per shoot, keypoint smoothing, cost per frame.

Makes synthetic row videos (``yolopc synth --video``: a camera panning across a bush wider than
the frame, with shake, blur and a brightness drift; every shoot's true identity in every frame),
runs a detector over them once, and replays its detections through each tracker of the
``trackers`` library (ByteTrack, SORT, OC-SORT) and through a no-tracker baseline (every
detection its own track), at the videos' 30 fps and at 15 fps (every second frame: twice the
motion between frames). Scored with the library's TrackEval-compatible metrics:

- MOTA, IDF1, ID switches (also per 100 true shoot-frames), at IoU 0.5;
- **picked once**: of the true shoots the detector finds in 3 or more frames, the share that
  end up in exactly one counted track (``tracks.json`` counts a track seen in 3 or more frames);
- the count of shoots per video against the truth;
- keypoint error (px, median over matched shoots' keypoints that the truth labels and the
  predicted grade owns) with and without the per-track smoothing;
- milliseconds per frame: the network with its post-processing, and the tracking with the
  per-track summary, in the same run.

The detector is ``--weights``, or by default a model trained as ``yolopc demo`` trains one
(its defaults: 240 scenes, 5 minutes), on scenes of other seeds than the videos'.

    python benchmarks/tracking.py                      # trains the demo model first
    python benchmarks/tracking.py --weights best.pt --videos 3 --frames 90

Prints the table and writes ``--out`` (default ``docs/results/tracking.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from helpers import RESULTS, WORK, cpu_name
from yolopc import schema
from yolopc.data.synth_video import RowVideoOptions, load_row_truth, make_row_video
from yolopc.detections import Detections
from yolopc.inference.predictor import Predictor, load_backend
from yolopc.inference.results import Results
from yolopc.track.summary import MIN_TRACK_FRAMES, TrackBook
from yolopc.track.tracker import NO_TRACK, TRACKERS, ShootTracker, TrackerOptions

MATCH_IOU = 0.5
REPORT_CONF = 0.25  # the no-tracker baseline reports what `yolopc predict` reports
SMOOTHING = (0.7, 0.5, 0.3)  # keypoint smoothing weights tried beside the default


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) x (M, 4) xyxy -> (N, M) IoU."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return inter / (area_a[:, None] + area_b[None] - inter + 1e-9)


def matches(iou: np.ndarray) -> list[tuple[int, int]]:
    """Hungarian pairs (truth row, prediction column) with IoU >= MATCH_IOU."""
    if not iou.size:
        return []
    rows, cols = linear_sum_assignment(-iou)
    return [(r, c) for r, c in zip(rows, cols) if iou[r, c] >= MATCH_IOU]


def detector(args: argparse.Namespace) -> Path:
    """--weights, or the demo's model trained in WORK/tracking/demo (reused)."""
    if args.weights:
        return args.weights
    best = args.work / "demo" / "train" / "weights" / "best.pt"
    if not best.exists():
        from yolopc.demo import run_demo
        from yolopc.demo_options import DemoOptions

        run_demo(DemoOptions(out=args.work / "demo", minutes=args.minutes, progress=False))
    return best


def detect(predictor: Predictor, video: Path) -> tuple[list[Results], float]:
    """The detector's results on every frame of a row video, and its ms per frame."""
    truth = load_row_truth(video / "truth.json")
    files = [video / frame.file for frame in truth.frames]
    started = time.perf_counter()
    results = list(predictor.stream(files))
    return results, 1000 * (time.perf_counter() - started) / len(files)


def replay(results: list[Results], method: str, options: TrackerOptions,
           step: int) -> tuple[list[tuple[np.ndarray, Detections]], dict[str, Any], float]:
    """Every ``step``-th frame's detections through a tracker (or ``none``): per frame
    (track ids, shoots), the tracks.json summary, and ms per frame of tracking + summary."""
    frames = results[::step]
    book = TrackBook("video", options.kpt_conf)
    tracker = None if method == "none" else ShootTracker(replace(options, tracker=method))
    out, next_id, seconds = [], 1, 0.0
    for index, result in enumerate(frames):
        started = time.perf_counter()
        if tracker is None:
            shoots = result.shoots.select(result.shoots.scores >= REPORT_CONF)
            ids = np.arange(next_id, next_id + len(shoots))
            next_id += len(shoots)
        else:
            shoots, ids = tracker.update(result.shoots)
        book.add(index, replace(result, shoots=shoots, track_ids=ids), ids)
        seconds += time.perf_counter() - started
        out.append((ids, shoots))
    return out, book.summary(MIN_TRACK_FRAMES), 1000 * seconds / len(frames)


def score_video(truth, tracked, summary: dict[str, Any], step: int) -> dict[str, Any]:
    """Per-video counts for the metrics (see the module docstring)."""
    from trackers.eval import compute_clear_metrics, compute_identity_metrics

    frames = truth.frames[::step]
    gt_ids, tr_ids, similarity = [], [], []
    kpt_errors: list[float] = []
    seen_by_detector: dict[int, int] = {}
    tracks_of: dict[int, set[int]] = {}
    counted = {t["track_id"] for t in summary["tracks"] if t["counted"]}
    for frame, (ids, shoots) in zip(frames, tracked):
        confirmed = ids != NO_TRACK
        boxes = shoots.boxes[confirmed]
        iou = box_iou(frame.shoots.boxes, boxes)
        gt_ids.append(frame.track_ids.astype(int))
        tr_ids.append(ids[confirmed].astype(int))
        similarity.append(iou)
        for r, c in matches(iou):
            true_id, track_id = int(frame.track_ids[r]), int(ids[confirmed][c])
            if track_id in counted:
                tracks_of.setdefault(true_id, set()).add(track_id)
            predicted = shoots.keypoints[confirmed][c]
            owned = np.asarray(schema.CLASS_KEYPOINT_MASK[int(frame.shoots.classes[r])], bool)
            # labelled in the truth, and given by the prediction (its grade owns the slot)
            both = owned & (frame.shoots.keypoints[r, :, 2] > 0) & (predicted[:, 2] > 0)
            if both.any():
                delta = predicted[both, :2] - frame.shoots.keypoints[r, both, :2]
                kpt_errors.extend(np.linalg.norm(delta, axis=1).tolist())
        for r, _ in matches(box_iou(frame.shoots.boxes, shoots.boxes)):
            true_id = int(frame.track_ids[r])
            seen_by_detector[true_id] = seen_by_detector.get(true_id, 0) + 1
    clear = compute_clear_metrics(gt_ids, tr_ids, similarity, MATCH_IOU)
    identity = compute_identity_metrics(gt_ids, tr_ids, similarity, MATCH_IOU)
    findable = [t for t, n in seen_by_detector.items() if n >= 3]
    true_shoots = sum(1 for t in truth.tracks if len(range(t.first_frame, t.last_frame + 1,
                                                            step)) >= MIN_TRACK_FRAMES)
    return {"clear": clear, "identity": identity, "shoot_frames": int(sum(map(len, gt_ids))),
            "findable": len(findable),
            "picked_once": sum(len(tracks_of.get(t, ())) == 1 for t in findable),
            "counted": summary["shoots"], "true_shoots": true_shoots,
            "kpt_errors": kpt_errors}


def aggregate(videos: list[dict[str, Any]]) -> dict[str, Any]:
    from trackers.eval import aggregate_clear_metrics, aggregate_identity_metrics

    clear = aggregate_clear_metrics([v["clear"] for v in videos])
    identity = aggregate_identity_metrics([v["identity"] for v in videos])
    frames = sum(v["shoot_frames"] for v in videos)
    findable = sum(v["findable"] for v in videos)
    errors = [e for v in videos for e in v["kpt_errors"]]
    return {"MOTA": float(clear["MOTA"]), "IDF1": float(identity["IDF1"]),
            "IDSW": int(clear["IDSW"]), "IDSW_per_100": 100.0 * clear["IDSW"] / max(frames, 1),
            "recall": float(clear["CLR_Re"]), "precision": float(clear["CLR_Pr"]),
            "IDP": float(identity["IDP"]), "IDR": float(identity["IDR"]),
            "picked_once": sum(v["picked_once"] for v in videos) / max(findable, 1),
            "findable": findable,
            "count_error": sum(abs(v["counted"] - v["true_shoots"]) for v in videos),
            "counted": sum(v["counted"] for v in videos),
            "true_shoots": sum(v["true_shoots"] for v in videos),
            "kpt_error_px": float(np.median(errors)) if errors else None,
            "kpt_error_p90_px": float(np.percentile(errors, 90)) if errors else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=Path, help="detector (default: train the demo's)")
    parser.add_argument("--minutes", type=float, default=5.0, help="demo training budget")
    parser.add_argument("--videos", type=int, default=3)
    parser.add_argument("--frames", type=int, default=90, help="frames per video at 30 fps")
    parser.add_argument("--seed", type=int, default=500, help="first video's seed")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="TrackerOptions fields other than the defaults, e.g. high_conf=0.5")
    parser.add_argument("--work", type=Path, default=WORK / "tracking")
    parser.add_argument("--out", type=Path, default=RESULTS / "tracking.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    weights = detector(args)
    backend = load_backend(weights)
    predictor = Predictor(backend, conf=0.1, keep_images=False)
    changes = {k: type(getattr(TrackerOptions(), k))(v) if getattr(TrackerOptions(), k)
               is not None else float(v) for k, v in (item.split("=", 1) for item in args.set)}
    defaults = replace(TrackerOptions(), **changes)
    videos, detections, network_ms = [], [], []
    for v in range(args.videos):
        folder = args.work / f"row{v}"
        video = RowVideoOptions(frames=args.frames, seed=args.seed + v, jitter_px=1.5, blur=1.2,
                                brightness=0.15)
        if not (folder / "truth.json").exists():
            make_row_video(folder, video)
        videos.append(load_row_truth(folder / "truth.json"))
        results, ms = detect(predictor, folder)
        detections.append(results)
        network_ms.append(ms)

    runs = [(method, defaults) for method in ("none", *TRACKERS)]
    runs += [("bytetrack", replace(defaults, smooth=weight)) for weight in SMOOTHING]
    rows = []
    for fps, step in ((30, 1), (15, 2)):
        for method, options in runs:
            options = replace(options, frame_rate=float(fps))
            scored, ms = [], []
            for truth, results in zip(videos, detections):
                tracked, summary, cost = replay(results, method, options, step)
                scored.append(score_video(truth, tracked, summary, step))
                ms.append(cost)
            label = method if method == "none" or options.smooth == defaults.smooth else (
                f"{method}, smooth {options.smooth:g}")
            rows.append({"fps": fps, "method": label, **aggregate(scored),
                         "track_ms": float(np.mean(ms))})
    result = {"cpu": cpu_name(), "threads": args.threads, "weights": str(weights),
              "imgsz": backend.imgsz, "videos": args.videos, "frames": args.frames,
              "video_options": {"pan_px": 8.0, "jitter_px": 1.5, "blur": 1.2,
                                "brightness": 0.15, "seeds": [args.seed + v
                                                              for v in range(args.videos)]},
              "tracker_defaults": defaults.to_dict(), "network_ms": float(np.mean(network_ms)),
              "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"{cpu_name()}, {args.threads} threads; detector {weights} at {backend.imgsz} px: "
          f"{result['network_ms']:.1f} ms a frame")
    print("| fps | tracker | MOTA | IDF1 | recall / precision | ID switches (per 100) | "
          "picked once | counted / true | keypoint px (median) | tracking ms/frame |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        kpt = f"{r['kpt_error_px']:.2f}" if r["kpt_error_px"] is not None else "-"
        print(f"| {r['fps']} | {r['method']} | {r['MOTA']:.3f} | {r['IDF1']:.3f} | "
              f"{r['recall']:.3f} / {r['precision']:.3f} | "
              f"{r['IDSW']} ({r['IDSW_per_100']:.2f}) | {r['picked_once']:.3f} "
              f"(of {r['findable']}) | {r['counted']} / {r['true_shoots']} | {kpt} | "
              f"{r['track_ms']:.2f} |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
