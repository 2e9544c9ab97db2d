"""Synthetic labels sit on the features the drawing makes, to the pixel.

Each part of a shoot is painted alone, with the same primitives ``paint_shoot`` uses, and its
drawn feature is read from the footprint: a tip is the footprint's pixel furthest along the
blade's last midrib step, a leaf base the pixel furthest back along its first step. Pixel
(i, j) has its centre at (i + 0.5, j + 0.5), so a label inside a pixel is at most 0.71 px from
that centre, and over many shoots the signed offsets average to zero; a half-pixel slip in the
drawing convention would move the average by 0.5 px in x and in y.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from yolopc.data.synth_shapes import (
    Blade,
    ShootShape,
    design_shoot,
    draw_polyline,
    paint_blade,
    paint_pixel,
)

CANVAS = 160
"""Side of the square canvas each shoot is drawn on, pixels."""
SHOOTS = 24
MAX_BIAS = 0.15
"""Largest mean signed offset (px, per axis) between a label and its drawn feature."""


def _shoots() -> list[ShootShape]:
    """Bud1 and Bud2 shoots 50-90 px long at any lean, placed at sub-pixel offsets."""
    rng = np.random.default_rng(11)
    shapes = []
    for n in range(SHOOTS):
        shape = design_shoot(rng, ("Bud1", "Bud2")[n % 2], rng.uniform(-100.0, 100.0))
        scaled = shape.transformed(rng.uniform(50.0, 90.0), np.zeros(2))
        x0, y0, x1, y1 = scaled.extent()
        offset = (CANVAS - (x0 + x1)) / 2 + rng.uniform(-0.5, 0.5), (
            CANVAS - (y0 + y1)) / 2 + rng.uniform(-0.5, 0.5)
        shapes.append(scaled.transformed(1.0, np.asarray(offset)))
    return shapes


@pytest.fixture(scope="module")
def shoots() -> list[ShootShape]:
    return _shoots()


def _blade_footprint(blade: Blade, point: np.ndarray | None = None) -> np.ndarray:
    """(CANVAS, CANVAS) bool: what ``paint_blade`` (and the keypoint's own pixel) fills."""
    mask = np.zeros((CANVAS, CANVAS), np.uint8)
    scratch = np.zeros((CANVAS, CANVAS, 3), np.uint8)
    paint_blade(scratch, blade, (0, 200, 0), 0.0, (mask, 1))
    if point is not None:
        paint_pixel(mask, point, 1)
    return mask.astype(bool)


def _centres(mask: np.ndarray) -> np.ndarray:
    """(M, 2) xy pixel centres of a mask's pixels."""
    rows, cols = np.nonzero(mask)
    return np.stack([cols + 0.5, rows + 0.5], axis=1)


def _furthest(mask: np.ndarray, origin: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """(2,) the centre of the mask's pixel furthest along ``unit``, nearest the line through
    ``origin`` among ties."""
    centres = _centres(mask)
    along = (centres - origin) @ unit
    ties = centres[along >= along.max() - 1e-9]
    across = np.abs((ties - origin) @ np.array([-unit[1], unit[0]]))
    return ties[np.argmin(across)]


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / np.linalg.norm(vector)


def _parts(shape: ShootShape) -> dict[str, Blade]:
    return dict(zip(("leaf1", "leaf2"), shape.leaves)) | {"bud": shape.bud}


def _tip_offsets(shoots: list[ShootShape]) -> np.ndarray:
    """(T, 2) drawn tip minus label, px, for every bud and leaf tip."""
    offsets = []
    for shape in shoots:
        parts = _parts(shape)
        for name, part in (("bud_top", "bud"), ("leaf1_top", "leaf1"), ("leaf2_top", "leaf2")):
            if part not in parts:
                continue
            blade, label = parts[part], shape.keypoints[name]
            unit = _unit(blade.midrib[-1] - blade.midrib[-2])
            offsets.append(_furthest(_blade_footprint(blade, label), label, unit) - label)
    return np.asarray(offsets)


def _base_offsets(shoots: list[ShootShape]) -> np.ndarray:
    """(B, 2) drawn leaf base minus label, px, for every leaf."""
    offsets = []
    for shape in shoots:
        parts = _parts(shape)
        for name, part in (("leaf1_base", "leaf1"), ("leaf2_base", "leaf2")):
            if part not in parts:
                continue
            blade, label = parts[part], shape.keypoints[name]
            unit = _unit(blade.midrib[0] - blade.midrib[1])
            offsets.append(_furthest(_blade_footprint(blade), label, unit) - label)
    return np.asarray(offsets)


def test_tip_labels_are_the_drawn_tips(shoots) -> None:
    offsets = _tip_offsets(shoots)
    assert len(offsets) == SHOOTS * 2 + SHOOTS // 2
    assert np.hypot(*offsets.T).max() <= 1.0
    assert np.abs(offsets.mean(axis=0)).max() < MAX_BIAS


def test_leaf_base_labels_are_where_the_drawn_leaf_starts(shoots) -> None:
    offsets = _base_offsets(shoots)
    assert len(offsets) == SHOOTS + SHOOTS // 2
    assert np.hypot(*offsets.T).max() <= 2.0
    assert np.abs(offsets.mean(axis=0)).max() < MAX_BIAS


def test_leaf_bases_lie_on_the_drawn_stem(shoots) -> None:
    for shape in shoots:
        stem = np.zeros((CANVAS, CANVAS), np.uint8)
        draw_polyline(stem, shape.stem, 1, shape.stem_width)
        for name in ("leaf1_base", "leaf2_base"):
            if name in shape.keypoints:
                x, y = shape.keypoints[name]
                assert stem[math.floor(y), math.floor(x)]


def test_picking_point_is_on_the_stem_axis_at_its_rounded_lower_end(shoots) -> None:
    """The stem ends in a round cap centred on the picking point: the drawn end lies up to the
    cap's radius below it, and the label sits on the stem's centre line.

    OpenCV draws a line of thickness t with pixel centres up to ceil(t / 2) from the pixel
    holding each point (5 px wide for t = 3), less along a diagonal.
    """
    for shape in shoots:
        label = shape.keypoints["picking_point"]
        down = _unit(shape.stem[0] - shape.stem[1])
        across = np.array([-down[1], down[0]])
        stem = np.zeros((CANVAS, CANVAS), np.uint8)
        draw_polyline(stem, shape.stem, 1, shape.stem_width)
        paint_pixel(stem, label, 1)
        centres = _centres(stem.astype(bool))
        along = (centres - label) @ down
        thickness = max(1, round(shape.stem_width))
        assert 0.5 < along.max() <= math.ceil(thickness / 2) + 0.75
        first_segment = float(np.linalg.norm(shape.stem[1] - shape.stem[0]))
        above_cap = (along < -thickness) & (along > -min(3 * thickness, first_segment))
        assert abs(((centres[above_cap] - label) @ across).mean()) < 0.5
