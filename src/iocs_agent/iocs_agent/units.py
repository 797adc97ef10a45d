"""The one place where the paper's pixel units become SI metres.

The paper's simulations are in pixels of a 640x480 top-view camera; everything inside this system is
in metres. A scenario written in pixels gives ``metres_per_pixel`` and is converted here once, when
it is loaded. The pixel plane is treated as a right-handed x-y plane (no y flip), as in the paper.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def px_to_m(value: ArrayLike, metres_per_pixel: float) -> NDArray[np.float64]:
    """Lengths or positions in pixels -> metres."""
    return np.asarray(value, dtype=float) * float(metres_per_pixel)


def m_to_px(value: ArrayLike, metres_per_pixel: float) -> NDArray[np.float64]:
    """Lengths or positions in metres -> pixels."""
    return np.asarray(value, dtype=float) / float(metres_per_pixel)
