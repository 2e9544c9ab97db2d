"""The fixed tables of yolopc: classes, keypoints, pose lines, colours, sigmas.

Everything else imports from here; no other module spells a keypoint index.
The order of ``KEYPOINT_NAMES`` is part of every file format and checkpoint:
never reorder it.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- classes -----------------------------------------------------------------

CLASS_NAMES: tuple[str, ...] = ("Bud1", "Bud2")
"""Class id -> name. 0 = Bud1 (one bud, one leaf), 1 = Bud2 (one bud, two leaves)."""

CLASS_IDS: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}
NUM_CLASSES = len(CLASS_NAMES)

# --- keypoints ---------------------------------------------------------------

KEYPOINT_NAMES: tuple[str, ...] = (
    "bud_top",
    "leaf1_top",
    "leaf2_top",
    "leaf1_base",
    "leaf2_base",
    "picking_point",
)
NUM_KEYPOINTS = len(KEYPOINT_NAMES)
KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

LABELME_KEYPOINT_LABELS: tuple[str, ...] = (
    "Bud_top",
    "First leaf_top",
    "Second leaf_top",
    "First leaf_bottom",
    "Second leaf_bottom",
    "Picking point",
)
"""Keypoint index -> the label used in Labelme files (paper Table 2)."""

CLASS_KEYPOINTS: dict[str, tuple[str, ...]] = {
    "Bud1": ("bud_top", "leaf1_top", "leaf1_base", "picking_point"),
    "Bud2": KEYPOINT_NAMES,
}
"""Which keypoints each class owns; the others are *absent* for that class."""

CLASS_KEYPOINT_MASK: tuple[tuple[bool, ...], ...] = tuple(
    tuple(name in CLASS_KEYPOINTS[cls] for name in KEYPOINT_NAMES) for cls in CLASS_NAMES
)
"""``CLASS_KEYPOINT_MASK[class_id][slot]`` is True when the class owns the slot."""

FLIP_IDX: tuple[int, ...] = tuple(range(NUM_KEYPOINTS))
"""Horizontal flip swaps no keypoint: tea keypoints have no left/right meaning."""

# Visibility values in label files (COCO / YOLO convention).
ABSENT = 0
"""Not labelled, or not owned by the class."""
OCCLUDED = 1
"""Labelled but hidden."""
VISIBLE = 2
"""Labelled and visible."""

# --- pose lines (paper Table 5) ----------------------------------------------


@dataclass(frozen=True)
class PoseLine:
    """A segment between two keypoints drawn and measured for a class."""

    name: str
    start: str
    end: str
    colour: str


POSE_LINES: dict[str, tuple[PoseLine, ...]] = {
    "Bud1": (
        PoseLine("bud_line", "bud_top", "leaf1_base", "red"),
        PoseLine("leaf1_line", "leaf1_top", "leaf1_base", "green"),
        PoseLine("stem_to_picking_point", "leaf1_base", "picking_point", "cyan"),
    ),
    "Bud2": (
        PoseLine("bud_line", "bud_top", "leaf1_base", "red"),
        PoseLine("leaf1_line", "leaf1_top", "leaf1_base", "green"),
        PoseLine("leaf2_line", "leaf2_top", "leaf2_base", "blue"),
        PoseLine("stem_between_leaves", "leaf1_base", "leaf2_base", "white"),
        PoseLine("stem_to_picking_point", "leaf2_base", "picking_point", "cyan"),
    ),
}

OVERALL_POSE_LINE = PoseLine("overall_pose_line", "picking_point", "bud_top", "magenta")
"""Runs from the picking point to the bud tip; its angle from the upward vertical is the pose."""

# --- colours (RGB, 0-255) ----------------------------------------------------

COLOURS_RGB: dict[str, tuple[int, int, int]] = {
    "green": (0, 200, 0),
    "dark blue": (0, 0, 139),
    "red": (230, 0, 0),
    "yellow": (255, 220, 0),
    "pink": (255, 105, 180),
    "purple": (128, 0, 160),
    "orange": (255, 140, 0),
    "blue": (30, 90, 255),
    "white": (255, 255, 255),
    "cyan": (0, 230, 230),
    "magenta": (255, 0, 255),
}

KEYPOINT_COLOURS: dict[str, str] = dict(
    zip(KEYPOINT_NAMES, ("green", "dark blue", "red", "yellow", "pink", "purple"))
)
"""Keypoint name -> paper colour name (Table 2)."""

CLASS_COLOURS: dict[str, str] = {"Bud1": "orange", "Bud2": "blue"}
"""Box colour per class (paper Table 2)."""

# --- sigmas ------------------------------------------------------------------

DEFAULT_EVAL_OKS_SIGMAS: tuple[float, ...] = (0.05,) * NUM_KEYPOINTS
"""Per-slot sigma of the OKS used for judging (docs/design.md section 4)."""

DEFAULT_KPT_LOSS_SIGMAS: tuple[float, ...] = (1.0 / 6.0,) * NUM_KEYPOINTS
"""Per-slot sigma of the OKS keypoint *training* loss: wider, so that keypoints learn."""

# --- breakdowns (paper sections 3.4 and 3.5) ---------------------------------

LIGHTING_BINS: tuple[tuple[str, int, int], ...] = (
    ("low", 20, 44),
    ("normal", 45, 121),
    ("medium", 122, 167),
    ("high", 168, 196),
)
"""(name, lowest, highest) mean grey level of an image, inclusive."""

LIGHTING_OUT_OF_RANGE = "out_of_range"


def lighting_bin(mean_grey: float) -> str:
    """Lighting bin of an image from its mean grey level (0-255), rounded to an integer."""
    level = int(round(mean_grey))
    for name, low, high in LIGHTING_BINS:
        if low <= level <= high:
            return name
    return LIGHTING_OUT_OF_RANGE


OCCLUSION_LEVELS: tuple[tuple[str, int, int], ...] = (
    ("none", 0, 0),
    ("light", 1, 30),
    ("moderate", 31, 60),
)
"""(name, lowest, highest) occlusion of a shoot in whole percent, inclusive."""

OCCLUSION_HEAVY = "heavy"
"""Beyond the paper's range (over 60%); the paper did not label such shoots."""
OCCLUSION_UNKNOWN = "unknown"
"""No occlusion recorded for the shoot."""


def occlusion_level(fraction: float | None) -> str:
    """Occlusion level of a shoot from the fraction (0-1) of its pixels hidden."""
    if fraction is None:
        return OCCLUSION_UNKNOWN
    percent = int(round(100.0 * fraction))
    for name, low, high in OCCLUSION_LEVELS:
        if low <= percent <= high:
            return name
    return OCCLUSION_HEAVY


# --- COCO ids ----------------------------------------------------------------


def coco_category_id(class_id: int) -> int:
    """COCO files number categories from 1: ``category_id = class_id + 1``."""
    return class_id + 1


def class_id_from_coco(category_id: int) -> int:
    """Inverse of :func:`coco_category_id`."""
    return category_id - 1


def coco_skeleton(class_name: str) -> list[list[int]]:
    """The class's pose lines as COCO ``skeleton`` pairs (1-based keypoint indices)."""
    return [
        [KEYPOINT_INDEX[line.start] + 1, KEYPOINT_INDEX[line.end] + 1]
        for line in POSE_LINES[class_name]
    ]


INPUT_MULTIPLE = 64
"""Network input sides are multiples of this many pixels: the stride of the coarsest level of
the largest presets (P6), so that every level's grid is whole."""


def imgsz_problem(imgsz: int) -> str | None:
    """What is wrong with ``imgsz`` as a network input side (pixels), or None."""
    if imgsz < INPUT_MULTIPLE or imgsz % INPUT_MULTIPLE:
        return (f"imgsz {imgsz}: must be a positive multiple of {INPUT_MULTIPLE} (the largest "
                "stride), e.g. 320 or 640")
    return None


def check_imgsz(imgsz: int) -> None:
    """``ValueError`` with :func:`imgsz_problem`'s message when ``imgsz`` is not a valid side."""
    problem = imgsz_problem(imgsz)
    if problem:
        raise ValueError(problem)
