"""How numbers are written in the reproduction report's text (claims table and Markdown)."""

from __future__ import annotations

import math


def number(value: float | None, digits: int = 1) -> str:
    """``value`` with ``digits`` decimals; ``-`` for None or non-finite; scientific from 1e5 on."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    if abs(value) >= 1e5:
        return f'{value:.2e}'
    return f'{value:.{digits}f}'


def percent(fraction: float) -> str:
    """A fraction in [0, 1] as a whole percentage, ``0.95 -> '95 %'``."""
    return f'{100 * fraction:.0f} %'


def interquartile(iqr: tuple[float, float] | None) -> str:
    """An interquartile range of ticks as ``q1-q3``; ``-`` if there is none."""
    return f'{number(iqr[0], 0)}-{number(iqr[1], 0)}' if iqr else '-'
