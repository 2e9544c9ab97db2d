"""Synthetic row videos: a camera pans along a tea row, with the true identity of every shoot.

One wide bush scene, the *panorama*, is drawn once with the frame's own camera (``fx = 1.35 *
frame width``, so a shoot is as many pixels long as in a ``generate_scene`` image of the frame's
size) and as many shoots per pixel as a frame of that size. Frame i is the panorama's pixels
from the integer corner ``(camera_x, camera_y)``: the camera moves ``i * pan_px`` px to the
right, rounded to whole pixels (the scene moves right to left in the frame), plus an optional
shake. The motion is a pure image translation (no parallax), so a shoot's truth in a frame is
its panorama truth minus the corner, exactly. Blur and brightness change only pixel values,
never where things are; with all three at 0 a frame is a plain crop of the panorama.

Files in the output folder: ``frames/000000.jpg`` (JPEG quality 95) and
``frames/000000_depth.png`` (16-bit mm) per frame, ``camera.json`` (the frame's intrinsics),
``truth.json`` (``synth_video_truth.truth_document``) and, when asked, ``row.mp4``. The
panorama may be wider than ``synth.MAX_ASPECT`` allows a photo (``synth.draw_scene`` does not
check it) but at most :data:`MAX_PANORAMA_WIDTHS` frames wide: drawing costs grow with its
width squared. Everything follows from the options: the same options give the same bytes.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.formats import Shoots, write_json
from yolopc.data.imageio import write_image
from yolopc.data.synth import (
    DIFFICULTIES,
    FOCAL_PER_WIDTH,
    JPEG_QUALITY,
    MAX_ASPECT,
    MIN_SIDE,
    Scene,
    camera_intrinsics,
    draw_scene,
    lighting_for,
)
from yolopc.data.synth_variety import Variety
from yolopc.data.synth_video_truth import (
    FrameTruth,
    RowTruth,
    TrackTruth,
    truth_document,
    truth_from_document,
)
from yolopc.progress import progress_bar

MAX_PANORAMA_WIDTHS = 8.0
"""Widest panorama, in frame widths (pan_px * (frames - 1) plus one frame and the shake margin)."""
SHAKE_MARGIN_SHARE = 0.05
"""The panorama reaches this share of the frame's shorter side beyond the camera's path on
every side, whatever jitter_px, so that a shaken video shows the scene of a steady one."""
JITTER_CLIP = 3.0
"""A frame's shake is clipped to this many standard deviations; jitter_px may be at most the
margin over this."""
MAX_BLUR = 10.0
"""Largest per-frame blur sigma, px."""
BRIGHTNESS_PERIOD_S = 4.0
"""Period of the slow brightness wave, seconds of video."""
VIDEO_FOURCC = "mp4v"
_PANORAMA_STREAM = 3
_FRAME_STREAM = 4
_BRIGHTNESS_STREAM = 5
"""Third seed words of the panorama's, the frames' and the brightness wave's generators
(``synth`` uses 1 and 2)."""
_FRAME_FILE = re.compile(r"\d{6}(_depth)?\.(jpg|png)")


@dataclass(frozen=True)
class RowVideoOptions:
    """What a row video shows; ``ValueError`` naming the option when one is out of range."""

    frames: int = 60
    """Frames written."""
    size: tuple[int, int] = (640, 480)
    """Frame (width, height), px."""
    pan_px: float = 8.0
    """Camera motion per frame, px, left to right (negative: right to left)."""
    jitter_px: float = 0.0
    """Standard deviation of a random per-frame camera shake, px, in x and y."""
    blur: float = 0.0
    """Largest sigma of a random per-frame Gaussian blur, px (0: none)."""
    brightness: float = 0.0
    """Amplitude of a slow brightness change: the gain goes 1 +- this."""
    fps: float = 30.0
    """Frames per second, of row.mp4 and of the brightness wave."""
    seed: int = 0
    """Seeds the panorama, the brightness wave and every frame's shake and blur."""
    difficulty: str = "normal"
    """The panorama's ``synth`` difficulty (its clutter, blur and noise)."""
    min_visible: float = 0.5
    """A shoot is in a frame's truth when at least this share of its box is inside the frame."""

    def __post_init__(self) -> None:
        if isinstance(self.size, list):
            object.__setattr__(self, "size", tuple(self.size))
        _check_options(self)


def _number(options: RowVideoOptions, name: str, low: float, high: float) -> None:
    value = getattr(options, name)
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.number))
            or not math.isfinite(value) or not low <= value <= high):
        raise ValueError(f"{name} must be a number from {low:g} to {high:g}, got {value!r}")


def _check_options(options: RowVideoOptions) -> None:
    for name, low in (("frames", 1), ("seed", 0)):
        value = getattr(options, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer of at least {low}, got {value!r}")
    size = options.size
    if (not isinstance(size, tuple) or len(size) != 2
            or not all(isinstance(side, (int, np.integer)) for side in size)
            or min(size) < MIN_SIDE or max(size) / min(size) > MAX_ASPECT):
        raise ValueError(f"size must be (width, height) in whole pixels, each at least "
                         f"{MIN_SIDE} and at most {MAX_ASPECT:g} times the other, got {size!r}")
    if options.difficulty not in DIFFICULTIES:
        raise ValueError(f"unknown difficulty {options.difficulty!r}; choose one of "
                         f"{', '.join(DIFFICULTIES)}")
    _number(options, "pan_px", -math.inf, math.inf)
    _number(options, "jitter_px", 0.0, _shake_margin(options) / JITTER_CLIP)
    _number(options, "blur", 0.0, MAX_BLUR)
    _number(options, "brightness", 0.0, 0.9)
    _number(options, "fps", 1e-3, 1e4)
    _number(options, "min_visible", 0.0, 1.0)
    widths = panorama_size(options)[0] / size[0]
    if widths > MAX_PANORAMA_WIDTHS:
        raise ValueError(
            f"pan_px {options.pan_px:g} over {options.frames} frames makes the panorama "
            f"{widths:.1f} frame widths wide, more than {MAX_PANORAMA_WIDTHS:g}: lower pan_px or "
            "frames (a longer row is several videos of different seeds)")


def panorama_size(options: RowVideoOptions) -> tuple[int, int]:
    """(width, height) px of the panorama that every frame of ``options`` is cut from."""
    width, height = options.size
    margin = _shake_margin(options)
    travel = math.ceil(abs(options.pan_px) * (options.frames - 1))
    return width + travel + 2 * margin, height + 2 * margin


def _shake_margin(options: RowVideoOptions) -> int:
    return math.ceil(SHAKE_MARGIN_SHARE * min(options.size))


def draw_panorama(options: RowVideoOptions) -> Scene:
    """The panorama: a ``synth`` scene of :func:`panorama_size`, seen with the frame's focal
    length, with the shoot count of a frame scaled by the panorama's area."""
    width, height = options.size
    pano_width, pano_height = panorama_size(options)
    settings = DIFFICULTIES[options.difficulty]
    area = pano_width * pano_height / (width * height)
    # synth draws fewer shoots in frames under 480 px (its small_frame share): aim at the
    # frame's own count range, undoing the share the panorama's size gets
    frame_share, pano_share = (_small_frame_share(size) for size in
                               (options.size, (pano_width, pano_height)))
    shoots = tuple(round(max(1, round(n * frame_share)) * area / pano_share)
                   for n in settings.shoots)
    settings = replace(settings, shoots=shoots)
    rng = np.random.default_rng([options.seed, 0, _PANORAMA_STREAM])
    return draw_scene(rng, (pano_width, pano_height), FOCAL_PER_WIDTH * width, settings,
                      Variety(), lighting_for(0, options.seed))


def _small_frame_share(size: tuple[int, int]) -> float:
    """The share of a difficulty's shoot count that ``synth`` draws in a frame of ``size``."""
    return float(np.clip(min(size) / 480, 0.5, 1.0))


def camera_path(options: RowVideoOptions) -> np.ndarray:
    """(frames, 2) int64: (camera_x, camera_y) of every frame, the panorama pixel at its
    top-left corner: the pan plus the frame's clipped shake, rounded half up to whole pixels."""
    margin = _shake_margin(options)
    start = margin + (math.ceil(-options.pan_px * (options.frames - 1)) if options.pan_px < 0
                      else 0)
    corners = np.zeros((options.frames, 2), np.int64)
    for frame in range(options.frames):
        limit = JITTER_CLIP * options.jitter_px
        shake = (_frame_draws(options, frame)[0] * options.jitter_px).clip(-limit, limit)
        corners[frame] = (start + math.floor(frame * options.pan_px + shake[0] + 0.5),
                          margin + math.floor(shake[1] + 0.5))
    return corners


def _frame_draws(options: RowVideoOptions, frame: int) -> tuple[np.ndarray, float]:
    """Frame ``frame``'s random draws, whatever the options: (2,) standard normal shake and a
    uniform 0-1 blur share."""
    rng = np.random.default_rng([options.seed, frame, _FRAME_STREAM])
    return rng.standard_normal(2), float(rng.random())


def brightness_gain(options: RowVideoOptions, frame: int) -> float:
    """The gain of frame ``frame``: ``1 + brightness * sin(2 pi t / BRIGHTNESS_PERIOD_S + phase)``
    at t = frame / fps s, the phase drawn from the seed."""
    phase = np.random.default_rng([options.seed, 0, _BRIGHTNESS_STREAM]).uniform(0, 2 * math.pi)
    seconds = frame / options.fps
    return 1.0 + options.brightness * math.sin(2 * math.pi * seconds / BRIGHTNESS_PERIOD_S + phase)


def render_frame(panorama: Scene, options: RowVideoOptions, frame: int,
                 corner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``frame`` cut at ``corner`` ((2,) camera_x, camera_y): (H, W, 3) uint8 BGR, blurred
    and brightened as the options say, and (H, W) uint16 depth in mm."""
    width, height = options.size
    x, y = (int(v) for v in corner)
    image = panorama.image[y:y + height, x:x + width].copy()
    depth = panorama.depth[y:y + height, x:x + width].copy()
    sigma = _frame_draws(options, frame)[1] * options.blur
    if sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    if options.brightness > 0:
        gained = image.astype(np.float32) * brightness_gain(options, frame)
        image = np.rint(gained).clip(0, 255).astype(np.uint8)
    return image, depth


def _shoot_in_frame(scene: Scene, k: int, corner: np.ndarray, options: RowVideoOptions
                    ) -> dict | None:
    """Shoot ``k`` (1-based, as in ``scene.ids``) in the frame at ``corner``, or None when less
    than ``min_visible`` of its box, or none of its pixels, is inside."""
    shoot = scene.shoots[k - 1]
    width, height = options.size
    x, y = (int(v) for v in corner)
    box = shoot.box - np.array([x, y, x, y], np.float64)
    clipped = box.copy()
    clipped[[0, 2]] = clipped[[0, 2]].clip(0, width)
    clipped[[1, 3]] = clipped[[1, 3]].clip(0, height)
    inside = ((clipped[2] - clipped[0]) * (clipped[3] - clipped[1])
              / ((box[2] - box[0]) * (box[3] - box[1])))
    if inside <= 0 or inside < options.min_visible:
        return None
    x0, y0, x1, y1 = (int(v) for v in clipped + np.array([x, y, x, y]))
    mask = shoot.mask[y0:y1, x0:x1]
    pixels = np.count_nonzero(mask)
    if pixels == 0:
        return None
    shown = np.count_nonzero(scene.ids[y0:y1, x0:x1][mask] == k)
    keypoints = np.zeros((schema.NUM_KEYPOINTS, 3), np.float64)
    for name, (kx, ky, occluded) in shoot.keypoints.items():
        frame_x, frame_y = kx - x, ky - y
        if 0 <= frame_x < width and 0 <= frame_y < height:
            keypoints[schema.KEYPOINT_INDEX[name]] = (
                frame_x, frame_y, schema.OCCLUDED if occluded else schema.VISIBLE)
    return {
        "class_id": schema.CLASS_IDS[shoot.class_name],
        "box": clipped,
        "keypoints": keypoints,
        "occlusion": round(1.0 - shown / pixels, 4),
        "truncated": bool(box[0] <= 0 or box[1] <= 0 or box[2] >= width or box[3] >= height),
        "visible_fraction": round(float(inside), 4),
    }


def row_truth(panorama: Scene, options: RowVideoOptions) -> RowTruth:
    """The truth of every frame; track ids 1, 2, ... in order of first appearance (then of
    the box's left edge, top edge), over the shoots seen in at least one frame."""
    corners = camera_path(options)
    seen = [{k: entry for k in range(1, len(panorama.shoots) + 1)
             if (entry := _shoot_in_frame(panorama, k, corner, options)) is not None}
            for corner in corners]
    first = {}
    for frame, shoots in enumerate(seen):
        for k, entry in shoots.items():
            first.setdefault(k, (frame, *entry["box"][:2], k))
    track_of = {k: n for n, k in enumerate(sorted(first, key=first.get), start=1)}
    frames = []
    for frame, (corner, shoots) in enumerate(zip(corners, seen)):
        order = sorted(shoots, key=track_of.get)
        entries = [shoots[k] for k in order]
        frames.append(FrameTruth(
            frame=frame, file=f"frames/{frame:06d}.jpg",
            camera_x=float(corner[0]), camera_y=float(corner[1]),
            track_ids=np.array([track_of[k] for k in order], np.int64),
            shoots=Shoots.stack([e["class_id"] for e in entries], [e["box"] for e in entries],
                                [e["keypoints"] for e in entries],
                                [e["occlusion"] for e in entries]),
            truncated=np.array([e["truncated"] for e in entries], bool),
            visible_fraction=np.array([e["visible_fraction"] for e in entries], np.float64),
        ))
    tracks = []
    for k, track_id in sorted(track_of.items(), key=lambda item: item[1]):
        shoot = panorama.shoots[k - 1]
        in_frames = [frame for frame, shoots in enumerate(seen) if k in shoots]
        tracks.append(TrackTruth(
            track_id=track_id, grade=shoot.class_name,
            class_id=schema.CLASS_IDS[shoot.class_name], first_frame=in_frames[0],
            last_frame=in_frames[-1], frames=len(in_frames),
            panorama_box=tuple(float(v) for v in shoot.box)))
    return RowTruth(fps=float(options.fps), size=tuple(options.size),
                    pan_px=float(options.pan_px), options=_options_dict(options),
                    frames=frames, tracks=tracks)


def _options_dict(options: RowVideoOptions) -> dict:
    document = asdict(options)
    document["size"] = list(options.size)
    return document


def load_row_truth(path: Path) -> RowTruth:
    """Read ``truth.json`` (or the folder that holds it) back into per-frame arrays;
    ``ValueError`` naming the file when it is not a row video's truth."""
    path = Path(path)
    if path.is_dir():
        path = path / "truth.json"
    try:
        return truth_from_document(json.loads(path.read_text()))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError,
            ValueError) as error:
        raise ValueError(f"{path}: not a row video's truth ({error!r})") from None


def make_row_video(out: Path, options: RowVideoOptions = RowVideoOptions(), video: bool = False,
                   progress: bool = False) -> dict:
    """Write a row video into ``out``: frames and depth maps, camera.json, truth.json and, with
    ``video``, row.mp4 (``OSError`` when OpenCV cannot write mp4v). Frames an earlier video left
    in ``out`` are removed. Returns a summary: frames, shoots (track identities), shoot_frames
    (shoots summed over frames), panorama (width, height) px, and the files written."""
    out = Path(out)
    frame_dir = out / "frames"
    frame_dir.mkdir(parents=True, exist_ok=True)
    for stale in frame_dir.iterdir():
        if _FRAME_FILE.fullmatch(stale.name):
            stale.unlink()
    (out / "row.mp4").unlink(missing_ok=True)
    panorama = draw_panorama(options)
    truth = row_truth(panorama, options)
    writer = _video_writer(out / "row.mp4", options) if video else None
    try:
        for frame in progress_bar(truth.frames, enabled=progress, desc="row video",
                                  unit="frame"):
            corner = (frame.camera_x, frame.camera_y)
            image, depth = render_frame(panorama, options, frame.frame, corner)
            write_image(out / frame.file, image, JPEG_QUALITY)
            write_image(frame_dir / f"{frame.frame:06d}_depth.png", depth)
            if writer is not None:
                writer.write(image)
    finally:
        if writer is not None:
            writer.release()
    (out / "camera.json").write_text(json.dumps(camera_intrinsics(options.size), indent=2))
    write_json(out / "truth.json", truth_document(truth))
    files = {"frames": str(frame_dir), "camera": str(out / "camera.json"),
             "truth": str(out / "truth.json"), "video": str(out / "row.mp4") if video else None}
    return {"frames": options.frames, "shoots": len(truth.tracks),
            "shoot_frames": sum(len(frame.track_ids) for frame in truth.frames),
            "panorama": list(panorama_size(options)), "files": files}


def _video_writer(path: Path, options: RowVideoOptions) -> cv2.VideoWriter:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*VIDEO_FOURCC),
                             float(options.fps), tuple(int(v) for v in options.size))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot open a {VIDEO_FOURCC} video writer (its build "
                      "lacks an MP4 encoder?); write the frames without video=True")
    return writer
