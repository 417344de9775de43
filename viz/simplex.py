"""The 2-simplex of mode beliefs, laid out on the plane (shared by the panel and figures).

Vertices: decoupled (τ=0) bottom-left, coupled (τ=1) top, blocked (τ=2)
bottom-right, on a unit-side equilateral triangle.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

MODE_NAMES = ("decoupled", "coupled", "blocked")
#: the paper's mode colours: red, orange ("techorange"), blue ("techblue")
MODE_COLORS = ("#d62728", "#f28e2b", "#1f77b4")
VERTICES = np.array([[0.0, 0.0], [0.5, np.sqrt(3.0) / 2.0], [1.0, 0.0]])


def simplex_xy(belief: NDArray[Any]) -> NDArray[np.float64]:
    """Barycentric -> Cartesian: (N, 3) beliefs (renormalised, NaN rows kept) -> (N, 2)."""
    b = np.atleast_2d(np.asarray(belief, dtype=float))
    s = b.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = b / np.where(s > 0, s, np.nan)
    return b @ VERTICES
