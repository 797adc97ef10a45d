"""Matplotlib for the project's figure writers: files only (Agg backend), imported on first use.

Every module that draws (the reproduction report, the bag analysis) gets pyplot from
:func:`pyplot`, so that importing it costs nothing until a figure is drawn and no display is ever
needed (tests and servers have none).
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Any


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path, dpi: int = 110) -> str:
    """Write ``fig`` to ``path`` (the format follows the suffix), close it; returns the file name."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return Path(path).name
