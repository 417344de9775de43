"""ocp — the belief-weighted MPC of the paper's §VI (eq. (qp)) with constraints.

The QP is built once per size in CasADi with the cycle's data as parameters;
IPOPT solves it, OSQP is the fallback, a hold is the last resort, and generated C
(qrqp) serves real-time loops::

    from ocp import MPCProblem, make_planner
    planner = make_planner("ipopt", n_p=12, m=2, horizon=10)
    res = planner.solve(MPCProblem(p_t=..., p_d=..., M=..., offset=...))
    res.u0, res.backend, res.reason
"""

from ocp.fallback import (
    BACKENDS,
    FallbackPlanner,
    Planner,
    PlannerResult,
    make_planner,
)
from ocp.problem import MPCProblem, StackedQP, StrainBound, stack_qp

__all__ = [
    "BACKENDS",
    "FallbackPlanner",
    "MPCProblem",
    "Planner",
    "PlannerResult",
    "StackedQP",
    "StrainBound",
    "make_planner",
    "stack_qp",
]
