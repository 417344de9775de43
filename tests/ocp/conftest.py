"""Shared fixtures for the ocp tests: one planner per backend, built once."""

from __future__ import annotations

import pytest

from ocp import make_planner
from ocp.instances import problem_set

N_P, M, T = 12, 2, 10


@pytest.fixture(scope="session")
def codegen_cache(tmp_path_factory: pytest.TempPathFactory):
    """Compiled libraries go to a per-session temp dir, not ~/.cache or the source tree."""
    return tmp_path_factory.mktemp("cadet-cache")


@pytest.fixture(scope="session")
def raw_planners(codegen_cache):
    """Each backend alone (no fallback, no time budget), built once per session."""
    return {
        name: make_planner(
            name, N_P, M, T, fallback=False, time_budget_s=None, cache_dir=codegen_cache
        )
        for name in ("ipopt", "osqp", "codegen")
    }


@pytest.fixture(scope="session")
def instances():
    """200 seeded instances, every third with active bounds."""
    return problem_set(200, N_P, M, seed=7)


@pytest.fixture(scope="session")
def reference_solutions(raw_planners, instances):
    """Solutions of the 200 instances by IPOPT and by OSQP (each backend is compared
    with a solver other than itself)."""
    return {name: [raw_planners[name].solve(p) for p in instances] for name in ("ipopt", "osqp")}
