"""Spring networks (sim2d/softbody.py), and the pymunk scene against the exact statics."""

from __future__ import annotations

import numpy as np

from sim2d import load_scenario, sample_trial
from sim2d.scene import Scene
from sim2d.softbody import (
    grid_edges,
    grid_index,
    grid_nodes,
    lumped_masses,
    modal_range,
    static_displacement,
    stiffness_matrix,
)


def test_grid() -> None:
    X = grid_nodes(3, 2, 10.0, (1.0, 2.0))
    assert X.shape == (6, 2)
    assert np.allclose(X[grid_index(3, 2, 1)], [21.0, 12.0])
    e = grid_edges(3, 2)
    assert len(e) == 2 * 2 + 3  # horizontal + vertical
    assert all(np.linalg.norm(X[i] - X[j]) == 10.0 for i, j in e)


def test_static_solve_translation_and_mass_scaling() -> None:
    # no anchors: moving one node translates the whole (connected) grid rigidly
    e = grid_edges(3, 3)
    L = stiffness_matrix(9, e, np.full(len(e), 5.0), np.zeros(9))
    L[0, 0] += 0.0
    d = static_displacement(
        L + np.diag(np.r_[0, np.zeros(8)]), np.array([4]), np.array([[2.0, -1.0]])
    )
    assert np.allclose(d, [2.0, -1.0])
    anchored = L + np.diag(np.full(9, 1.0))
    free = np.setdiff1d(np.arange(9), [4])
    m = lumped_masses(anchored, free, 0.01, scaling=True)
    assert np.isclose(m[free].mean(), 0.01)
    lo, hi = modal_range(anchored, m, free)
    lo_u, hi_u = modal_range(anchored, lumped_masses(anchored, free, 0.01, False), free)
    assert 0 < lo < hi and hi / lo <= hi_u / lo_u + 1e-9  # scaling narrows the spectrum


def test_pymunk_settles_to_the_exact_linear_solution() -> None:
    """The simulated zero-length offset springs are exactly the linear network."""
    sc = load_scenario("pancreas").with_overrides(
        {"disturbance.respiration_amplitude_mm": 0.0, "disturbance.cardiac_amplitude_mm": 0.0}
    )
    setup = sample_trial(sc, "coupled", seed=3)
    scene = Scene(setup)
    u = np.array([4.0, -3.0])
    scene.step_cycle(u)
    for _ in range(30):
        scene.step_cycle(np.zeros(2))
    n = setup.n_nodes
    L = stiffness_matrix(
        n,
        np.vstack([setup.edges, setup.adhesion]),
        np.r_[setup.edge_k, np.full(len(setup.adhesion), setup.adhesion_k)],
        setup.anchor_k,
    )
    d = static_displacement(L, setup.grasp, np.tile(u, (len(setup.grasp), 1)))
    err = np.abs(scene.positions - setup.rest - d).max()
    assert err < 1e-3 * np.abs(d).max(), err
