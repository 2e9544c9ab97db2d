"""How far the synthetic scenes may range beyond their difficulty, and the broad recipe.

:class:`Variety` holds the settings of one scene that ``synth.generate_scene`` takes besides its
difficulty; its defaults draw the scenes every earlier version drew (same seeds, same scenes).
:func:`broad_variety` draws a difficulty and a variety per scene for a corpus as broad as the
generator allows (``yolopc synth --broad``), e.g. to pretrain a model: every difficulty, camera
distances from close-ups to tiny shoots, canopy tilts, blur and noise from clean to poor, and
grade mixes from mostly Bud1 to mostly Bud2. The lighting bins cycle in every corpus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from yolopc import schema

DISTANCE_RANGE = (0.55, 1.8)
"""Camera distance, times the default one, of a broad corpus (log-uniform): at 0.55 a shoot is
1.8 times its default size in pixels (a close-up), at 1.8 it is 0.55 times (tiny)."""
TILT_RANGE = (0.0, 0.35)
"""Canopy tilt of a broad corpus: the canopy's depth grows by this share from the bottom row to
the middle row (the default, 0.14, is a camera pitched a little down onto the bush)."""
BLUR_RANGE = (0.5, 2.5)
"""Blur of a broad corpus, times the difficulty's (defocus, motion)."""
NOISE_RANGE = (0.5, 2.0)
"""Sensor noise of a broad corpus, times the difficulty's."""
BUD2_SHARE_RANGE = (0.2, 0.8)
"""Share of Bud2 shoots per scene in a broad corpus."""


@dataclass(frozen=True)
class Variety:
    """Settings of one scene besides its difficulty; the defaults are the original scenes."""

    distance: float = 1.0
    """Every depth (shoots, bush, the leaves in front) times this: farther shoots are smaller."""
    tilt: float = 0.14
    """Canopy tilt (see ``TILT_RANGE``)."""
    blur: float = 1.0
    """The difficulty's blur sigma times this."""
    noise: float = 1.0
    """The difficulty's noise sigma times this."""
    bud2_share: float | None = None
    """Chance that a shoot is a Bud2; None: the grades alternate from a random first one."""

    def __post_init__(self) -> None:
        for name in ("distance", "blur", "noise"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"variety {name} must be a positive number, got {value!r}")
        if not (isinstance(self.tilt, (int, float)) and 0.0 <= self.tilt <= 0.6):
            raise ValueError(f"variety tilt must be from 0 to 0.6, got {self.tilt!r}")
        if self.bud2_share is not None and not 0.0 <= self.bud2_share <= 1.0:
            raise ValueError(f"variety bud2_share must be from 0 to 1, got {self.bud2_share!r}")

    def to_dict(self) -> dict:
        return {"distance": round(self.distance, 4), "tilt": round(self.tilt, 4),
                "blur": round(self.blur, 4), "noise": round(self.noise, 4),
                "bud2_share": None if self.bud2_share is None else round(self.bud2_share, 4)}


def broad_variety(rng: np.random.Generator) -> tuple[str, Variety]:
    """(difficulty, variety) of one scene of a broad corpus, drawn from the ranges above."""
    difficulty = ("easy", "normal", "hard")[int(rng.integers(3))]
    low, high = (math.log(v) for v in DISTANCE_RANGE)
    variety = Variety(
        distance=float(math.exp(rng.uniform(low, high))),
        tilt=float(rng.uniform(*TILT_RANGE)),
        blur=float(rng.uniform(*BLUR_RANGE)),
        noise=float(rng.uniform(*NOISE_RANGE)),
        bud2_share=float(rng.uniform(*BUD2_SHARE_RANGE)),
    )
    return difficulty, variety


def shoot_grade(rng: np.random.Generator, variety: Variety, first_class: int, n: int) -> str:
    """The grade of the ``n``-th shoot of a scene (see ``Variety.bud2_share``)."""
    if variety.bud2_share is None:
        return schema.CLASS_NAMES[(first_class + n) % 2]
    return "Bud2" if rng.random() < variety.bud2_share else "Bud1"
