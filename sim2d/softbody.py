"""Mass-spring networks: grids, the linear stiffness matrix, static solves, modes.

Every spring in sim2d is a *zero-length spring with offset anchors* between
non-rotating nodes: the force on node ``j`` from a spring (i, j, k) is

.. math::  f_j = -k\\,(x_j - x_i - r_{ij}),\\qquad r_{ij} = X_j - X_i,

with ``X`` the rest positions. Unlike a spring with a rest length, it is
isotropic (as stiff sideways as along its axis) and exactly linear in the
node positions, so the x and y equations decouple and share one scalar
stiffness matrix ``L`` (a weighted graph Laplacian plus the anchor springs on
its diagonal). The pymunk scene (:mod:`sim2d.scene`) integrates these
springs; this module gives the exact settled state (used to generate
reachable desired targets and as the benchmark's reference) and the
frequency range that sets the time step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import eigh, solve


def grid_nodes(
    cols: int, rows: int, spacing_mm: float, origin_mm: tuple[float, float]
) -> NDArray[np.float64]:
    """Rest positions of a ``cols × rows`` grid, shape (cols*rows, 2) mm.

    Node ``(c, r)`` has index ``r * cols + c``; column 0 is the lowest x and
    row 0 the lowest y.
    """
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    pts = np.stack([c.ravel(), r.ravel()], axis=1).astype(np.float64) * spacing_mm
    return pts + np.asarray(origin_mm, dtype=np.float64)


def grid_index(cols: int, col: int, row: int) -> int:
    """Index of grid node ``(col, row)`` in :func:`grid_nodes` order."""
    return row * cols + col


def grid_edges(cols: int, rows: int) -> NDArray[np.int64]:
    """Structural (horizontal and vertical) neighbour pairs, shape (E, 2).

    Zero-length springs are isotropic, so no shear diagonals are needed for
    shear stiffness.
    """
    edges = []
    for r in range(rows):
        for c in range(cols):
            i = grid_index(cols, c, r)
            if c + 1 < cols:
                edges.append((i, i + 1))
            if r + 1 < rows:
                edges.append((i, i + cols))
    return np.asarray(edges, dtype=np.int64).reshape(-1, 2)


def stiffness_matrix(
    n: int,
    edges: NDArray[np.int64],
    edge_k: NDArray[np.float64],
    anchor_k: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Scalar stiffness matrix ``L`` (n, n) of zero-length springs.

    ``L = Σ_e k_e (e_i - e_j)(e_i - e_j)ᵀ + diag(anchor_k)``; the 2D stiffness
    is ``L ⊗ I_2``.
    """
    L = np.zeros((n, n))
    for (i, j), k in zip(edges, edge_k):
        L[i, i] += k
        L[j, j] += k
        L[i, j] -= k
        L[j, i] -= k
    L[np.diag_indices(n)] += anchor_k
    return L


def static_displacement(
    L: NDArray[np.float64],
    fixed: NDArray[np.int64],
    fixed_disp: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Settled displacement (n, 2) when nodes ``fixed`` are moved by ``fixed_disp``.

    Solves ``L_ff d_f = -L_fc d_c`` for both axes (anchors at rest, no contact).
    """
    n = L.shape[0]
    free = np.setdiff1d(np.arange(n), fixed)
    d = np.zeros((n, 2))
    d[fixed] = fixed_disp
    try:
        d[free] = solve(L[np.ix_(free, free)], -L[np.ix_(free, fixed)] @ d[fixed], assume_a="pos")
    except np.linalg.LinAlgError:
        raise ValueError(
            "scenario: an organ is not held in place (no anchor springs, adhesion or "
            "grasp reaches some of its nodes): give it anchor_stiffness or "
            "border_anchor_stiffness > 0"
        ) from None
    return d


def lumped_masses(
    L: NDArray[np.float64], free: NDArray[np.int64], node_mass: float, scaling: bool
) -> NDArray[np.float64]:
    """Node masses (n,): ``node_mass`` each, or scaled by ``L_ii`` (mean ``node_mass``).

    Mass scaling (a departure from uniform density, which only changes the
    transient, never the settled response) equalises the local natural
    frequencies ``sqrt(L_ii / m_i)``, which allows a larger stable time step.
    """
    n = L.shape[0]
    m = np.full(n, float(node_mass))
    if scaling:
        diag = np.diag(L)[free]
        m[free] = node_mass * diag / diag.mean()
    return m


def modal_range(
    L: NDArray[np.float64], masses: NDArray[np.float64], free: NDArray[np.int64]
) -> tuple[float, float]:
    """Lowest and highest natural angular frequency (rad/s) of the free nodes."""
    K = L[np.ix_(free, free)]
    M = np.diag(masses[free])
    w2 = eigh(K, M, eigvals_only=True)
    return float(np.sqrt(max(w2[0], 0.0))), float(np.sqrt(w2[-1]))
