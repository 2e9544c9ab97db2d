"""Drawing pieces of the synthetic tea scenes (see ``synth.py``): blades, shoots, old leaves.

Coordinates are continuous pixel coordinates, x right and y down: pixel (column i, row j)
covers ``[i, i + 1) x [j, j + 1)``, as in Labelme and COCO. Shapes reach OpenCV in fixed
point (``shift``), and its drawing (no anti-aliasing) rounds every vertex to the nearest pixel
centre and fills the pixels on the outline too: a drawn tip or leaf base lies within a pixel of
its keypoint, on average on it, and the keypoint's own pixel is always painted, so the keypoint
sits on the part it names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from yolopc import schema
from yolopc.data.imageio import mean_grey

SUBPIXEL_BITS = 4
_FIXED_ONE = 1 << SUBPIXEL_BITS

Colour = tuple[int, int, int]
"""A BGR colour, 0-255 per channel."""

# Old (background and occluding) tea leaves: dark and olive greens, BGR.
OLD_LEAF_PALETTE: tuple[Colour, ...] = (
    (36, 90, 48),
    (30, 72, 36),
    (40, 96, 70),
    (48, 108, 54),
    (36, 84, 66),
)
TWIG_COLOUR: Colour = (46, 70, 98)


# --- primitives ---------------------------------------------------------------


def _fixed(points: np.ndarray) -> np.ndarray:
    """(N, 2) continuous pixel coordinates -> (N, 2) int32 fixed-point OpenCV coordinates."""
    # OpenCV puts integer coordinates at pixel centres, which are at +0.5 here.
    return np.round((np.asarray(points, np.float64) - 0.5) * _FIXED_ONE).astype(np.int32)


def fill_polygon(canvas: np.ndarray, polygon: np.ndarray, value) -> None:
    """Fill a polygon ((N, 2) pixels) on a canvas with ``value`` (a colour or a scalar)."""
    cv2.fillPoly(canvas, [_fixed(polygon)], value, cv2.LINE_8, SUBPIXEL_BITS)


def draw_polyline(canvas: np.ndarray, points: np.ndarray, value, thickness: float) -> None:
    """Draw an open polyline ((N, 2) pixels), ``thickness`` t in pixels (at least 1).

    OpenCV paints pixel centres up to ceil(t / 2) px from the line, with round ends: a line
    of t >= 2 is 2 ceil(t / 2) + 1 pixels across (5 for t = 3).
    """
    width = max(1, int(round(thickness)))
    cv2.polylines(canvas, [_fixed(points)], False, value, width, cv2.LINE_8, SUBPIXEL_BITS)


def paint_pixel(canvas: np.ndarray, point: np.ndarray, value) -> None:
    """Set the one pixel that holds ``point`` ((2,) pixels)."""
    canvas[math.floor(point[1]), math.floor(point[0])] = value


def direction(angle_deg: float) -> np.ndarray:
    """Unit vector (2,) at ``angle_deg`` from the upward vertical, positive leaning right."""
    angle = np.radians(angle_deg)
    return np.array([np.sin(angle), -np.cos(angle)])


def scaled_colour(colour: Colour, factor: float) -> Colour:
    """A colour made brighter (factor > 1) or darker, clipped to 0-255."""
    return tuple(int(min(255.0, max(0.0, c * factor))) for c in colour)


# --- blades: leaves and buds -------------------------------------------------


@dataclass(frozen=True)
class Blade:
    """A curved pointed shape from ``midrib[0]`` (base) to ``midrib[-1]`` (tip).

    midrib: (N, 2) pixels; left, right: (2N, 2) closed polygons of the halves beside it.
    """

    midrib: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def transformed(self, scale: float, offset: np.ndarray) -> Blade:
        """The blade scaled about the origin, then moved by ``offset`` ((2,) pixels)."""
        return Blade(*(part * scale + offset for part in (self.midrib, self.left, self.right)))

    def points(self) -> np.ndarray:
        """(M, 2) every outline point."""
        return np.concatenate([self.left, self.right])


def make_blade(
    base: np.ndarray,
    tip: np.ndarray,
    width: float,
    bend: float,
    profile: tuple[float, float] = (0.6, 1.0),
    halves: tuple[float, float] = (1.0, 1.0),
    samples: int = 20,
) -> Blade:
    """A blade from ``base`` to ``tip`` ((2,) pixels) whose midrib is a quadratic curve.

    width: greatest width (pixels); bend: sideways shift of the midrib's middle, as a
    fraction of the length (signed); profile: exponents (a, b) of the width along the
    midrib, ``t**a * (1 - t)**b``; halves: width factors of the left and right halves
    (below 1 for a half-folded young leaf).
    """
    base, tip = np.asarray(base, np.float64), np.asarray(tip, np.float64)
    axis = tip - base
    normal = np.array([-axis[1], axis[0]])
    control = (base + tip) / 2 + normal * bend
    t = np.linspace(0.0, 1.0, samples)[:, None]
    midrib = (1 - t) ** 2 * base + 2 * (1 - t) * t * control + t**2 * tip
    tangent = 2 * (1 - t) * (control - base) + 2 * t * (tip - control)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    side = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    a, b = profile
    shape = t**a * (1 - t) ** b
    half_width = 0.5 * width * shape / shape.max()
    left_edge = midrib + side * half_width * halves[0]
    right_edge = midrib - side * half_width * halves[1]
    return Blade(
        midrib=midrib,
        left=np.concatenate([midrib, left_edge[::-1]]),
        right=np.concatenate([midrib, right_edge[::-1]]),
    )


def paint_blade(
    image: np.ndarray,
    blade: Blade,
    colour: Colour,
    shade: float,
    footprint: tuple[np.ndarray, float] | None = None,
    midrib_colour: Colour | None = None,
) -> None:
    """Paint a blade on ``image`` (H, W, 3): the left half lit by ``shade``, the right darkened.

    footprint: optional (canvas, value): the blade's outline is also filled with value there
    (a mask, a height map). midrib_colour: draw the midrib as a thin line in this colour.
    """
    fill_polygon(image, blade.left, scaled_colour(colour, 1.0 + shade))
    fill_polygon(image, blade.right, scaled_colour(colour, 1.0 - shade))
    if midrib_colour is not None:
        draw_polyline(image, blade.midrib, midrib_colour, 1)
    if footprint is not None:
        canvas, value = footprint
        fill_polygon(canvas, blade.left, value)
        fill_polygon(canvas, blade.right, value)


def old_leaf_blade(rng: np.random.Generator, centre: np.ndarray, length: float) -> Blade:
    """A mature tea leaf of ``length`` pixels centred on ``centre`` ((2,) pixels), any angle."""
    axis = direction(rng.uniform(0.0, 360.0)) * length / 2
    return make_blade(
        centre - axis,
        centre + axis,
        width=length * rng.uniform(0.36, 0.48),
        bend=rng.uniform(-0.12, 0.12),
        profile=(0.8, 0.9),
        halves=(rng.uniform(0.85, 1.0), rng.uniform(0.85, 1.0)),
        samples=12,
    )


def old_leaf_colour(rng: np.random.Generator, brightness: float) -> Colour:
    """A dark or olive green from the palette, jittered, times ``brightness``."""
    base = np.asarray(OLD_LEAF_PALETTE[rng.integers(len(OLD_LEAF_PALETTE))], np.float64)
    jittered = base + rng.uniform(-8.0, 8.0, 3)
    return scaled_colour(tuple(jittered), brightness)


# --- the shoot model ---------------------------------------------------------


@dataclass(frozen=True)
class ShootShape:
    """One tea shoot: its keypoints and the parts drawn between them.

    keypoints: name -> (2,) pixels, exactly the class's own (``schema.CLASS_KEYPOINTS``);
    stem: (N, 2) polyline from the picking point up to leaf1_base; stem_width: pixels;
    bud: leaf1_base -> bud_top; leaves: leaf1 (leaf1_base -> leaf1_top), then leaf2 for Bud2.
    """

    class_name: str
    keypoints: dict[str, np.ndarray]
    stem: np.ndarray
    stem_width: float
    bud: Blade
    leaves: tuple[Blade, ...]

    def transformed(self, scale: float, offset: np.ndarray) -> ShootShape:
        """The shoot scaled about the origin, then moved by ``offset`` ((2,) pixels)."""
        offset = np.asarray(offset, np.float64)
        return ShootShape(
            class_name=self.class_name,
            keypoints={name: p * scale + offset for name, p in self.keypoints.items()},
            stem=self.stem * scale + offset,
            stem_width=self.stem_width * scale,
            bud=self.bud.transformed(scale, offset),
            leaves=tuple(leaf.transformed(scale, offset) for leaf in self.leaves),
        )

    def extent(self) -> np.ndarray:
        """(4,) xyxy pixels that hold every pixel the shoot can paint."""
        outline = np.concatenate([self.bud.points(), *(leaf.points() for leaf in self.leaves)])
        reach = self.stem_width / 2 + 1.0
        points = np.concatenate([self.stem, np.stack(list(self.keypoints.values()))])
        return np.concatenate([
            np.minimum(outline.min(axis=0), points.min(axis=0) - reach),
            np.maximum(outline.max(axis=0), points.max(axis=0) + reach),
        ]) + np.array([-1.0, -1.0, 1.0, 1.0])


def design_shoot(rng: np.random.Generator, class_name: str, lean_deg: float) -> ShootShape:
    """A shoot of class ``class_name`` with its picking point at (0, 0).

    Its overall pose line (picking point -> bud top) is 1 pixel long and leans ``lean_deg``
    from upright (positive: the tip to the right); scale it with :meth:`ShootShape.transformed`.
    """
    is_bud2 = class_name == "Bud2"
    kp = {"picking_point": np.zeros(2)}
    stem_angle = rng.normal(0.0, 8.0)
    node = kp["picking_point"]
    if is_bud2:
        node = node + rng.uniform(0.35, 0.7) * direction(stem_angle)
        kp["leaf2_base"] = node
        stem_angle += rng.normal(0.0, 8.0)
    kp["leaf1_base"] = node + rng.uniform(0.3, 0.6 if is_bud2 else 0.8) * direction(stem_angle)
    bud_angle = stem_angle + rng.normal(0.0, 6.0)
    kp["bud_top"] = kp["leaf1_base"] + direction(bud_angle)  # the bud is 1 unit long
    side = rng.choice([-1.0, 1.0])
    leaf1_length = rng.uniform(0.75, 1.25)
    kp["leaf1_top"] = kp["leaf1_base"] + leaf1_length * direction(
        bud_angle + side * rng.uniform(20.0, 60.0))
    if is_bud2:
        leaf2_side = -side if rng.random() < 0.8 else side
        leaf2_length = rng.uniform(1.0, 1.6)
        kp["leaf2_top"] = kp["leaf2_base"] + leaf2_length * direction(
            bud_angle + leaf2_side * rng.uniform(40.0, 85.0))

    # Turn and shrink so that the overall pose line has the wanted lean and unit length.
    overall = kp["bud_top"] - kp["picking_point"]
    turn = np.radians(lean_deg - np.degrees(np.arctan2(overall[0], -overall[1])))
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    unit = 1.0 / np.linalg.norm(overall)
    kp = {name: rotation @ p * unit for name, p in kp.items()}

    stem_nodes = ["picking_point", "leaf2_base", "leaf1_base"] if is_bud2 else [
        "picking_point", "leaf1_base"]
    leaves = [_young_leaf(rng, kp["leaf1_base"], kp["leaf1_top"], 0.42, 0.55)]
    if is_bud2:
        leaves.append(_young_leaf(rng, kp["leaf2_base"], kp["leaf2_top"], 0.45, 0.6))
    bud_width = rng.uniform(0.24, 0.32) * unit  # widths were in bud lengths
    return ShootShape(
        class_name=class_name,
        keypoints={name: kp[name] for name in schema.CLASS_KEYPOINTS[class_name]},
        stem=np.stack([kp[name] for name in stem_nodes]),
        stem_width=rng.uniform(0.08, 0.12) * unit,
        bud=make_blade(kp["leaf1_base"], kp["bud_top"], bud_width, rng.uniform(-0.05, 0.05),
                       profile=(0.35, 1.3)),
        leaves=tuple(leaves),
    )


def _young_leaf(rng: np.random.Generator, base: np.ndarray, tip: np.ndarray,
                min_width: float, max_width: float) -> Blade:
    """A tender leaf from base to tip; width a fraction (min_width-max_width) of its length."""
    length = float(np.linalg.norm(tip - base))
    return make_blade(base, tip, width=length * rng.uniform(min_width, max_width),
                      bend=rng.uniform(-0.15, 0.15),
                      halves=(rng.uniform(0.65, 1.0), rng.uniform(0.65, 1.0)))


def shoot_colours(rng: np.random.Generator) -> dict[str, Colour]:
    """Tender yellow-green BGR colours of one shoot's parts: stem, bud, leaf1, leaf2."""
    brightness = rng.uniform(0.85, 1.1)
    means = {"stem": (76, 160, 132), "bud": (118, 214, 186),
             "leaf1": (70, 196, 150), "leaf2": (60, 170, 120)}
    return {part: scaled_colour(tuple(np.asarray(bgr) + rng.uniform(-10.0, 10.0, 3)),
                                brightness) for part, bgr in means.items()}


def paint_shoot(image: np.ndarray, mask: np.ndarray, shape: ShootShape,
                colours: dict[str, Colour]) -> None:
    """Paint a shoot on ``image`` (H, W, 3) and its footprint (1) on ``mask`` (H, W) uint8."""
    for canvas, stem_value in ((image, colours["stem"]), (mask, 1)):
        draw_polyline(canvas, shape.stem, stem_value, shape.stem_width)
    leaves = dict(zip(("leaf1", "leaf2"), shape.leaves))
    for part in ("leaf2", "leaf1"):  # the older leaf first, so that it lies behind
        if part in leaves:
            paint_blade(image, leaves[part], colours[part], 0.06, (mask, 1),
                        midrib_colour=scaled_colour(colours[part], 1.12))
    paint_blade(image, shape.bud, colours["bud"], 0.05, (mask, 1))
    # A keypoint's own pixel is always part of the shoot, even at a needle-thin tip.
    tip_parts = {"bud_top": "bud", "leaf1_top": "leaf1", "leaf2_top": "leaf2"}
    for name, point in shape.keypoints.items():
        paint_pixel(image, point, colours[tip_parts.get(name, "stem")])
        paint_pixel(mask, point, 1)


# --- the bush behind the shoots ----------------------------------------------


def paint_background(
    rng: np.random.Generator,
    size: tuple[int, int],
    leaf_length: tuple[float, float],
    cover: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping old tea leaves and a few twigs filling the frame.

    size: (width, height); leaf_length: (min, max) pixels; cover: how many leaves deep the
    frame is covered on average. Returns (H, W, 3) uint8 BGR and (H, W) float32 height in mm
    of each pixel's leaf above the canopy surface (0-30, higher leaves are lit brighter).
    """
    width, height = size
    mottle = cv2.resize(rng.uniform(0.6, 1.4, (height // 16 + 2, width // 16 + 2)),
                        (width, height), interpolation=cv2.INTER_CUBIC)
    image = (np.array([14, 30, 16], np.float64) * mottle[..., None]).clip(0, 255)
    image = image.astype(np.uint8)
    heights = np.zeros((height, width), np.float32)

    mean_length = float(np.mean(leaf_length))
    leaves = int(cover * width * height / (0.27 * mean_length**2))
    twigs = int(rng.integers(2, 6))
    layers = np.sort(rng.uniform(0.0, 30.0, leaves + twigs))
    is_twig = np.zeros(len(layers), bool)
    is_twig[rng.choice(len(layers), twigs, replace=False)] = True
    margin = leaf_length[1] / 2
    for layer, twig in zip(layers, is_twig):
        centre = rng.uniform([-margin, -margin], [width + margin, height + margin])
        brightness = 0.55 + 0.6 * layer / 30.0
        if twig:
            steps = np.cumsum(direction(rng.uniform(0, 360)) * mean_length
                              + rng.normal(0, mean_length / 3, (5, 2)), axis=0)
            points = centre + steps
            thickness = max(1.0, mean_length / 22)
            draw_polyline(image, points, scaled_colour(TWIG_COLOUR, brightness), thickness)
            draw_polyline(heights, points, float(layer), thickness)
            continue
        blade = old_leaf_blade(rng, centre, rng.uniform(*leaf_length))
        colour = old_leaf_colour(rng, brightness)
        paint_blade(image, blade, colour, rng.uniform(0.0, 0.12), (heights, float(layer)),
                    midrib_colour=scaled_colour(colour, 1.25))
    noise = rng.normal(0.0, 3.0, image.shape)
    image = (image + noise).clip(0, 255).astype(np.uint8)
    return cv2.GaussianBlur(image, (0, 0), rng.uniform(0.8, 1.3)), heights


def expose_photo(image: np.ndarray, rng: np.random.Generator, blur_sigma: float,
                 noise_sigma: float, lighting: str) -> np.ndarray:
    """Blur, expose and add noise so that the mean grey lands inside the ``lighting`` bin.

    The tone curve ``1 - (1 - x) ** e`` darkens (e < 1) or brightens (e > 1); e is found by
    bisection on a subsample, aiming at the middle part of the bin.
    """
    low, high = next((lo, hi) for name, lo, hi in schema.LIGHTING_BINS if name == lighting)
    target = low + (high - low) * rng.uniform(0.3, 0.7)
    # a blurred white can come out a hair above 1 in float32, where the tone curve is NaN
    linear = cv2.GaussianBlur(image.astype(np.float32) / 255, (0, 0), blur_sigma).clip(0, 1)
    noise = rng.normal(0.0, noise_sigma, image.shape).astype(np.float32)

    def develop(exposure: float, step: int) -> np.ndarray:
        toned = 255 * (1 - (1 - linear[::step, ::step]) ** exposure) + noise[::step, ::step]
        return np.round(toned.clip(0, 255)).astype(np.uint8)

    log_low, log_high = -6.0, 6.0
    for _ in range(40):
        log_exposure = (log_low + log_high) / 2
        grey = mean_grey(develop(math.exp(log_exposure), 3))
        if abs(grey - target) < 0.25:
            break
        if grey < target:
            log_low = log_exposure
        else:
            log_high = log_exposure
    return develop(math.exp(log_exposure), 1)
