"""Progress bars that are drawn only for a person watching a terminal.

When stdout or stderr is not a terminal (CI, ``nohup``, ``make demo > log``) a bar would write
a redraw per step into the log; there the commands print only their summary lines.
"""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


def interactive() -> bool:
    """Whether both stdout and stderr are terminals."""
    return sys.stdout.isatty() and sys.stderr.isatty()


def progress_bar(iterable: Any = None, *, enabled: bool = True, **options: Any) -> tqdm:
    """``tqdm(iterable, **options)``, disabled unless ``enabled`` and :func:`interactive`."""
    return tqdm(iterable, disable=not (enabled and interactive()), **options)
