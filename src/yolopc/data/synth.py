"""Procedural tea-bush photos with exact labels: a data source for tests, the demo and benchmarks.

No public tea data can ship with yolopc, so this module draws its own scenes: a bush of dark old
leaves, tender Bud1 and Bud2 shoots built from a small geometric model (so their keypoints are
exact), old leaves in front of some shoots, a depth map and a global lighting level. The images
are cartoons of tea bushes. They make the pipeline testable end to end; they are not a claim
about real photos, and scores on them say nothing about scores on real ones.

Files per image NAME (``tea_00000``, ``tea_00001``, ...) in the output folder:
``NAME.jpg`` (JPEG quality 95), ``NAME.json`` (Labelme 5.x, as an annotator would save it) and
``NAME_depth.png`` (16-bit, millimetres); ``camera.json`` holds the pinhole intrinsics.

What the truth means:

- box: the tight box of every pixel the shoot paints, hidden ones included;
- occlusion: the fraction of the shoot's pixels that show something drawn in front of it
  (read from an id buffer), never above 0.60 (the paper did not label such shoots);
- a keypoint is occluded when its pixel shows something in front of the shoot.

Image i depends only on ``(seed, i)`` and, for its lighting bin, on ``(seed, i // 4)``: every
block of four images holds one image of each bin of ``schema.LIGHTING_BINS``.
Coordinates follow ``synth_shapes``: pixel (i, j) covers ``[i, i + 1) x [j, j + 1)``.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from yolopc import schema
from yolopc.data.imageio import decode_image, encode_image, mean_grey, write_image
from yolopc.data.synth_shapes import (
    ShootShape,
    design_shoot,
    direction,
    expose_photo,
    old_leaf_blade,
    old_leaf_colour,
    paint_background,
    paint_blade,
    paint_shoot,
    scaled_colour,
    shoot_colours,
)
from yolopc.data.synth_variety import Variety, broad_variety, shoot_grade
from yolopc.progress import progress_bar

LABELME_VERSION = "5.4.1"
JPEG_QUALITY = 95
MIN_SIDE = 64
"""Smallest width or height accepted, pixels."""
MAX_ASPECT = 3.0
"""Largest accepted ratio of the longer side to the shorter."""
FOCAL_PER_WIDTH = 1.35
"""fx = fy = 1.35 * width."""
SHOOT_DEPTH_MM = (450, 650)
SHOOT_LENGTH_MM = (25.0, 60.0)
"""Real length of a shoot's overall pose line (picking point -> bud top)."""
OLD_LEAF_LENGTH_MM = (40.0, 85.0)
CANOPY_BOTTOM_MM = (730.0, 750.0)
"""Depth of the canopy surface at the bottom edge (at the default camera distance); it leans
away to about 1.33x at the top with the default tilt (``Variety.tilt``)."""
MAX_OCCLUSION = 0.60
LIGHTING_BLOCK = 4
"""Every block of this many consecutive images covers all lighting bins."""
_LIGHTING_STREAM = 1
_VARIETY_STREAM = 2
"""Third seed word of a block's lighting generator, so that it never equals an image's."""
_PLACEMENT_TRIES = 30
_MAX_BOX_OVERLAP = 0.3
"""Largest share of the smaller box that two shoots' boxes may have in common."""


@dataclass(frozen=True)
class Difficulty:
    """How cluttered the scenes are."""

    shoots: tuple[int, int]
    """(fewest, most) shoots in a frame of 480 px or more on its short side."""
    background_cover: float
    """How many old leaves deep the bush covers the frame on average."""
    occluders_per_shoot: float
    """Mean number of old leaves drawn in front of each shoot."""
    blur_sigma: float
    """Blur of the whole photo, pixels."""
    noise_sigma: float
    """Sensor noise of the whole photo, grey levels."""


DIFFICULTIES: dict[str, Difficulty] = {
    "easy": Difficulty((2, 4), 1.6, 0.15, 0.5, 1.5),
    "normal": Difficulty((3, 7), 2.4, 0.6, 0.6, 2.5),
    "hard": Difficulty((5, 12), 3.4, 1.8, 1.0, 5.0),
}


@dataclass(frozen=True)
class ShootTruth:
    """One labelled shoot.

    box: (4,) xyxy pixels; keypoints: name -> (x, y, occluded), the class's own only, in
    ``schema.CLASS_KEYPOINTS`` order; occlusion: fraction of its pixels hidden (0-0.60);
    mask: (H, W) bool, every pixel it paints, hidden ones included.
    """

    class_name: str
    box: np.ndarray
    keypoints: dict[str, tuple[float, float, bool]]
    occlusion: float
    depth_mm: int
    length_mm: float
    mask: np.ndarray


@dataclass(frozen=True)
class Scene:
    """One synthetic photo and its truth.

    image: (H, W, 3) uint8 BGR, the pixels that get JPEG-encoded; depth: (H, W) uint16 mm;
    ids: (H, W) int32, what each pixel shows: 0 the bush, k > 0 ``shoots[k - 1]`` (k is its
    Labelme group id), -k the k-th occluding leaf; background_depth: (H, W) float32 mm of the
    bush alone; lighting: the bin aimed at; mean_grey: of the image after JPEG encode/decode.
    """

    image: np.ndarray
    depth: np.ndarray
    ids: np.ndarray
    background_depth: np.ndarray
    shoots: list[ShootTruth]
    lighting: str
    mean_grey: float


@dataclass(frozen=True)
class _Item:
    """A thing drawn over the bush: a shoot, or (shape None) an old leaf in front of one.

    image: (H, W, 3) uint8, meaningful under mask; mask: (H, W) bool.
    """

    depth_mm: int
    image: np.ndarray
    mask: np.ndarray
    shape: ShootShape | None = None
    length_mm: float = 0.0


def camera_intrinsics(size: tuple[int, int]) -> dict:
    """The pinhole camera of every synthetic image of ``size`` (width, height)."""
    width, height = int(size[0]), int(size[1])
    focal = FOCAL_PER_WIDTH * width
    return {"fx": focal, "fy": focal, "cx": width / 2, "cy": height / 2,
            "width": width, "height": height, "depth_unit": "mm"}


def lighting_for(index: int, seed: int) -> str:
    """The lighting bin of image ``index``: a permutation of the bins per block of four."""
    block_rng = np.random.default_rng([seed, index // LIGHTING_BLOCK, _LIGHTING_STREAM])
    order = block_rng.permutation(len(schema.LIGHTING_BINS))
    return schema.LIGHTING_BINS[order[index % LIGHTING_BLOCK]][0]


def generate_scene(index: int, seed: int = 0, size: tuple[int, int] = (640, 480),
                   difficulty: str = "normal", variety: Variety | None = None) -> Scene:
    """Draw image ``index`` of the synthetic set ``seed``; size is (width, height); variety:
    distance, tilt, blur, noise and grade mix (``synth_variety``; None: the defaults)."""
    _check_arguments(size, difficulty, seed)
    if not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"index must be a non-negative integer, got {index!r}")
    variety = variety or Variety()
    settings = DIFFICULTIES[difficulty]
    settings = replace(settings, blur_sigma=settings.blur_sigma * variety.blur,
                       noise_sigma=settings.noise_sigma * variety.noise)
    return draw_scene(np.random.default_rng([seed, index]), size, FOCAL_PER_WIDTH * size[0],
                      settings, variety, lighting_for(index, seed))


def draw_scene(rng: np.random.Generator, size: tuple[int, int], fx: float,
               settings: Difficulty, variety: Variety, lighting: str) -> Scene:
    """A scene of ``size`` (width, height) px seen with focal length ``fx`` px, unchecked (no
    ``MAX_ASPECT``: a row panorama is wide); ``generate_scene`` checks and seeds it."""
    width, height = size
    bush_depth = np.mean(CANOPY_BOTTOM_MM) * variety.distance * (1 + variety.tilt)  # middle row
    old_leaf_px = tuple(fx * mm / bush_depth for mm in OLD_LEAF_LENGTH_MM)
    bush, leaf_heights = paint_background(rng, size, old_leaf_px, settings.background_cover)
    background_depth = _canopy_depth(rng, size, fx, variety) - leaf_heights
    shoots = _shoots(rng, size, fx, settings, variety)
    items = shoots + _occluders(rng, shoots, fx, settings, variety.distance)
    items.sort(key=lambda item: item.depth_mm, reverse=True)  # far first: painter's order
    items = _without_heavy_occlusion(items)

    image, depth = bush.copy(), background_depth.copy()
    ids = np.zeros((height, width), np.int32)
    shoot_items: list[_Item] = []
    occluder_count = 0
    for item in items:
        image[item.mask] = item.image[item.mask]
        depth[item.mask] = item.depth_mm
        if item.shape is None:
            occluder_count += 1
            ids[item.mask] = -occluder_count
        else:
            shoot_items.append(item)
            ids[item.mask] = len(shoot_items)

    photo = expose_photo(image, rng, settings.blur_sigma, settings.noise_sigma, lighting)
    return Scene(
        image=photo,
        depth=np.round(depth).astype(np.uint16),
        ids=ids,
        background_depth=background_depth.astype(np.float32),
        shoots=[_truth(item, ids, k) for k, item in enumerate(shoot_items, start=1)],
        lighting=lighting,
        mean_grey=mean_grey(decode_image(encode_image(photo, ".jpg", JPEG_QUALITY),
                                          "synthetic image")),
    )


def synthesize(out: Path, images: int, seed: int = 0, size: tuple[int, int] = (640, 480),
               difficulty: str = "normal", embed_images: bool = False,
               progress: bool = False, broad: bool = False) -> dict:
    """Write ``images`` synthetic photos with Labelme labels, depth maps and camera.json.

    broad: every image draws its own difficulty and :class:`Variety` (``broad_variety``, from
    ``(seed, index)`` alone; ``difficulty`` is then unused). Returns a summary: images, shoots
    per class, images per lighting bin (measured on the written JPEGs), shoots per occlusion
    level, images per difficulty, the range of camera distances, and the folder written.
    """
    if isinstance(images, bool) or not isinstance(images, (int, np.integer)) or images < 1:
        raise ValueError(f"images must be an integer of at least 1, got {images!r}")
    _check_arguments(size, difficulty, seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "camera.json").write_text(json.dumps(camera_intrinsics(size), indent=2))
    summary = {
        "images": int(images),
        "shoots": {name: 0 for name in schema.CLASS_NAMES},
        "lighting": {name: 0 for name, _, _ in schema.LIGHTING_BINS},
        "occlusion": {name: 0 for name, _, _ in schema.OCCLUSION_LEVELS},
        "difficulty": {name: 0 for name in DIFFICULTIES},
        "distance": [],
        "folder": str(out),
    }
    distances: list[float] = []
    for index in progress_bar(range(images), enabled=progress, desc="synth", unit="image"):
        drawn, variety = difficulty, Variety()
        if broad:
            drawn, variety = broad_variety(np.random.default_rng([seed, index, _VARIETY_STREAM]))
        scene = generate_scene(index, seed, size, drawn, variety)
        summary["difficulty"][drawn] += 1
        distances.append(variety.distance)
        name = f"tea_{index:05d}"
        write_image(out / f"{name}.jpg", scene.image, JPEG_QUALITY)
        write_image(out / f"{name}_depth.png", scene.depth)
        image_data = None
        if embed_images:
            image_data = base64.b64encode((out / f"{name}.jpg").read_bytes()).decode("ascii")
        document = labelme_document(scene, f"{name}.jpg", image_data)
        (out / f"{name}.json").write_text(json.dumps(document, indent=2, ensure_ascii=False))
        bin_name = schema.lighting_bin(scene.mean_grey)
        summary["lighting"][bin_name] = summary["lighting"].get(bin_name, 0) + 1
        for shoot in scene.shoots:
            summary["shoots"][shoot.class_name] += 1
            level = schema.occlusion_level(shoot.occlusion)
            summary["occlusion"][level] = summary["occlusion"].get(level, 0) + 1
    summary["distance"] = [round(min(distances), 3), round(max(distances), 3)]
    return summary


def labelme_document(scene: Scene, image_path: str, image_data: str | None = None) -> dict:
    """The Labelme 5.x document of a scene: a rectangle and the keypoints per shoot."""
    height, width = scene.image.shape[:2]
    shapes = []
    for group_id, shoot in enumerate(scene.shoots, start=1):
        x0, y0, x1, y1 = shoot.box
        shapes.append(_labelme_shape(shoot.class_name, [(x0, y0), (x1, y1)], group_id,
                                     "rectangle", description=f"occlusion={shoot.occlusion:.2f}"))
        for name, (x, y, occluded) in shoot.keypoints.items():
            label = schema.LABELME_KEYPOINT_LABELS[schema.KEYPOINT_INDEX[name]]
            shapes.append(_labelme_shape(label, [(x, y)], group_id, "point",
                                         flags={"occluded": True} if occluded else {}))
    return {"version": LABELME_VERSION, "flags": {}, "shapes": shapes, "imagePath": image_path,
            "imageData": image_data, "imageHeight": height, "imageWidth": width}


def _labelme_shape(label: str, points: list[tuple[float, float]], group_id: int,
                   shape_type: str, description: str = "", flags: dict | None = None) -> dict:
    return {"label": label, "points": [[round(float(x), 2), round(float(y), 2)] for x, y in points],
            "group_id": group_id, "description": description, "shape_type": shape_type,
            "flags": flags or {}, "mask": None}


def _check_arguments(size: tuple[int, int], difficulty: str, seed: int) -> None:
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"unknown difficulty {difficulty!r}; choose one of "
                         f"{', '.join(DIFFICULTIES)}")
    if (len(size) != 2 or not all(isinstance(side, (int, np.integer)) for side in size)
            or min(size) < MIN_SIDE):
        raise ValueError(f"size must be (width, height) in whole pixels, each at least "
                         f"{MIN_SIDE}, got {size!r}")
    if max(size) / min(size) > MAX_ASPECT:
        raise ValueError(f"size {size!r} is too elongated: the longer side may be at most "
                         f"{MAX_ASPECT:g} times the shorter")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def _canopy_depth(rng: np.random.Generator, size: tuple[int, int], fx: float,
                  variety: Variety) -> np.ndarray:
    """(H, W) depth in mm of the canopy surface: a plane leaning away towards the top."""
    width, height = size
    rows = (np.arange(height) + 0.5 - height / 2) / fx  # normalised image y of each row
    slope = variety.tilt / (height / 2 / fx)  # the plane Z * (1 + slope * y) = constant
    at_bottom = rng.uniform(*CANOPY_BOTTOM_MM) * variety.distance
    depth = at_bottom * (1 + variety.tilt) / (1 + slope * rows)
    return np.repeat(depth[:, None], width, axis=1).astype(np.float32)


def _shoots(rng: np.random.Generator, size: tuple[int, int], fx: float,
            settings: Difficulty, variety: Variety) -> list[_Item]:
    """Shoots of alternating class (or ``variety.bud2_share``) at distinct depths, placed inside
    the frame, few overlaps."""
    fewest, most = settings.shoots
    small_frame = float(np.clip(min(size) / 480, 0.5, 1.0))  # small frames: fewer shoots
    count = int(rng.integers(max(1, round(fewest * small_frame)),
                             max(1, round(most * small_frame)) + 1))
    first_class = int(rng.integers(2))
    nearest, farthest = (round(mm * variety.distance) for mm in SHOOT_DEPTH_MM)
    depths = rng.choice(np.arange(nearest, farthest + 1), count, replace=False)
    items, boxes = [], []
    for n, depth in enumerate(depths):
        class_name = shoot_grade(rng, variety, first_class, n)
        placed = _place_shoot(rng, class_name, int(depth), size, fx, boxes)
        if placed is None:
            continue
        shape, length_mm = placed
        boxes.append(shape.extent())
        image = np.zeros((size[1], size[0], 3), np.uint8)
        mask = np.zeros((size[1], size[0]), np.uint8)
        paint_shoot(image, mask, shape, shoot_colours(rng))
        items.append(_Item(int(depth), image, mask.astype(bool), shape, length_mm))
    return items


def _place_shoot(rng: np.random.Generator, class_name: str, depth_mm: int,
                 size: tuple[int, int], fx: float,
                 taken: list[np.ndarray]) -> tuple[ShootShape, float] | None:
    """A posed shoot whose extent fits the frame and overlaps no ``taken`` box much."""
    width, height = size
    for _ in range(_PLACEMENT_TRIES):
        lean = rng.uniform(-45.0, 45.0) if rng.random() < 0.85 else rng.uniform(-100.0, 100.0)
        length_mm = rng.uniform(*SHOOT_LENGTH_MM)
        shape = design_shoot(rng, class_name, lean).transformed(fx * length_mm / depth_mm, 0.0)
        extent = shape.extent()
        x0, y0, x1, y1 = extent
        if x1 - x0 > width or y1 - y0 > height:
            continue
        offset = rng.uniform([-x0, -y0], [width - x1, height - y1])
        box = extent + np.tile(offset, 2)
        if all(_box_overlap(box, other) <= _MAX_BOX_OVERLAP for other in taken):
            return shape.transformed(1.0, offset), length_mm
    return None


def _box_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection of two xyxy boxes over the smaller one's area."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    smaller = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
    return max(0.0, w) * max(0.0, h) / smaller


def _occluders(rng: np.random.Generator, shoots: list[_Item], fx: float,
               settings: Difficulty, distance: float) -> list[_Item]:
    """Old leaves a little in front of shoots, each over a random pixel of its shoot."""
    used_depths = {item.depth_mm for item in shoots}
    items = []
    for shoot in shoots:
        rows, cols = np.nonzero(shoot.mask)
        for _ in range(rng.poisson(settings.occluders_per_shoot)):
            depth = shoot.depth_mm - round(int(rng.integers(15, 61)) * distance)
            while depth in used_depths:
                depth -= 1
            used_depths.add(depth)
            length = fx * rng.uniform(*OLD_LEAF_LENGTH_MM) / depth
            pixel = rng.integers(len(rows))
            over = np.array([cols[pixel] + 0.5, rows[pixel] + 0.5])
            centre = over + direction(rng.uniform(0.0, 360.0)) * length * rng.uniform(0.15, 0.5)
            image = np.zeros_like(shoot.image)
            mask = np.zeros(shoot.mask.shape, np.uint8)
            colour = old_leaf_colour(rng, rng.uniform(0.9, 1.25))
            paint_blade(image, old_leaf_blade(rng, centre, length), colour,
                        rng.uniform(0.0, 0.12), (mask, 1),
                        midrib_colour=scaled_colour(colour, 1.25))
            items.append(_Item(depth, image, mask.astype(bool)))
    return items


def _without_heavy_occlusion(items: list[_Item]) -> list[_Item]:
    """Drop items until no shoot is hidden over MAX_OCCLUSION (items: far first).

    The most hidden shoot loses the occluding leaf that shows most over it; a shoot that only
    other shoots hide is dropped itself.
    """
    items = list(items)
    while items:
        ids = np.zeros(items[0].mask.shape, np.int32)
        for n, item in enumerate(items, start=1):
            ids[item.mask] = n
        hidden = {n: 1.0 - np.count_nonzero(ids[item.mask] == n + 1) / np.count_nonzero(item.mask)
                  for n, item in enumerate(items) if item.shape is not None}
        worst = max(hidden, key=hidden.get, default=None)
        if worst is None or hidden[worst] <= MAX_OCCLUSION:
            return items
        shown = np.bincount(ids[items[worst].mask], minlength=len(items) + 1)[1:]
        leaves = [n for n, item in enumerate(items) if item.shape is None and shown[n] > 0]
        del items[max(leaves, key=lambda n: shown[n]) if leaves else worst]
    return items


def _truth(item: _Item, ids: np.ndarray, shoot_id: int) -> ShootTruth:
    """The labels of shoot ``shoot_id`` read from the final id buffer."""
    rows, cols = np.nonzero(item.mask)
    box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], np.float64)
    keypoints = {}
    for name, (x, y) in item.shape.keypoints.items():
        covered = ids[math.floor(y), math.floor(x)] != shoot_id
        keypoints[name] = (float(x), float(y), bool(covered))
    shown = np.count_nonzero(ids[item.mask] == shoot_id)
    return ShootTruth(
        class_name=item.shape.class_name,
        box=box,
        keypoints=keypoints,
        occlusion=1.0 - shown / len(rows),
        depth_mm=item.depth_mm,
        length_mm=item.length_mm,
        mask=item.mask,
    )
