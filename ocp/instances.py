"""Random MPC instances for tests and benchmarks (seeded, explicit generator)."""

from __future__ import annotations

import numpy as np

from ocp.problem import MPCProblem, StrainBound

__all__ = ["random_problem", "problem_set"]


def random_problem(
    rng: np.random.Generator, n_p: int, m: int, *, active: bool = False, n_g: int = 0
) -> MPCProblem:
    """One instance; ``active=True`` draws a far target / near-edge start so bounds bind.

    Interior instances: error ~ N(0, 1 mm), offsets well inside the 40 mm workspace,
    so the unconstrained optimum is usually feasible. Active instances: error up to
    ~60 mm and offsets up to 48 mm (sometimes outside the workspace), tighter
    ``u_max`` in [1, 5] mm: the command box and the workspace rows bind.
    """
    M = rng.normal(0.0, 0.6, (n_p, m)) * rng.uniform(0.2, 1.0)
    if active:
        p_t = rng.normal(0.0, rng.uniform(10.0, 60.0), n_p)
        offset = rng.uniform(-48.0, 48.0, m)
        u_max = rng.uniform(1.0, 5.0)
    else:
        p_t = rng.normal(0.0, 1.0, n_p)
        offset = rng.uniform(-10.0, 10.0, m)
        u_max = 5.0
    strain = None
    if n_g:
        J_g = rng.normal(0.0, 0.5, (n_g, m))
        strain = StrainBound(J_g, rng.normal(0.0, 1.0, n_g), np.zeros(n_g), rng.uniform(3.0, 6.0))
    return MPCProblem(
        p_t=p_t,
        p_d=rng.normal(0.0, 0.5, n_p),
        M=M,
        offset=offset,
        q_weight=float(rng.uniform(0.5, 2.0)),
        r_weight=float(rng.uniform(0.01, 0.2)),
        u_max=u_max,
        workspace=40.0,
        strain=strain,
    )


def problem_set(n: int, n_p: int, m: int, seed: int = 0, n_g: int = 0) -> list[MPCProblem]:
    """``n`` instances, every third with active bounds."""
    rng = np.random.default_rng(seed)
    return [random_problem(rng, n_p, m, active=i % 3 == 2, n_g=n_g) for i in range(n)]
