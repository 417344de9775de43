"""The belief-weighted MPC problem of the paper's §VI and its stacked QP.

One control cycle hands the planner an :class:`MPCProblem`: the current and
desired target features, the belief-weighted local control Jacobian
``M_t = b_t(tau=1) mu_t(g_t) J_g`` and the constraint data. :func:`stack_qp`
writes the QP of eq. (qp) literally (``Gamma``, ``Phi``, ``Q_bar``, ``R_bar``)
plus the constraints the toolkit adds; it is the numpy reference every backend
is tested against and the data the OSQP backend is fed.

Constraints beyond the paper (all hard; the paper's QP has none):

* command box ``|u_k|_inf <= u_max`` (mm per cycle);
* workspace box ``|offset + sum_{j<=k} u_j|_inf <= workspace`` around the grasp
  start (mm);
* optional linearised proxy-strain bound ``|g_hat_{k+1} - g_rest|_inf <= s_max``
  with ``g_hat_{k+1} = g_t + J_g sum_{j<=k} u_j``.

Departure (feasibility by a recovery funnel): a start that already violates the
workspace or strain bound would make the hard QP infeasible. Instead of
softening with slacks (which would grow the QP and make "hard" approximate), a
violated bound is relaxed *only as much as moving back at the full rate u_max
requires*: per coordinate ``i`` with ``|offset_i| > workspace`` the step-k bound
is ``max(workspace, |offset_i| - (k+1) u_max)``, and a strain row's bound is
``max(s_max, |g_t - g_rest| + |J_g| r_k)`` with ``r_k`` that forced recovery
displacement. Whenever the start satisfies the bounds they are exactly the hard
bounds; when it does not, the only feasible commands move back at full rate, and
the QP is always feasible for finite data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "MPCProblem",
    "StrainBound",
    "StackedQP",
    "stack_qp",
    "constraint_bounds",
    "prediction_matrices",
    "flat_parameters",
    "parameter_size",
    "max_violation",
    "project_to_bounds",
]


def _array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> FloatArray:
    """A finite float64 read-only copy of ``value``; ValueError naming ``name``."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be a real array, got complex values")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real array, got {type(value).__name__}") from exc
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    arr.flags.writeable = False
    return arr


def _positive(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}") from exc
    if not (np.isfinite(x) and x > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return x


@dataclass(frozen=True)
class StrainBound:
    """Linearised proxy-strain bound ``|g_t + J_g sum_{j<=k} u_j - g_rest|_inf <= s_max``."""

    J_g: FloatArray
    """Proxy deformation Jacobian ``J_g``, shape ``(n_g, m)`` (mm per mm)."""
    g_t: FloatArray
    """Current proxy features, shape ``(n_g,)`` (mm)."""
    g_rest: FloatArray
    """Proxy features at rest, shape ``(n_g,)`` (mm)."""
    s_max: float
    """Largest allowed feature deviation from rest (mm), > 0."""

    def __post_init__(self) -> None:
        J = _array("strain.J_g", self.J_g)
        if J.ndim != 2 or J.shape[0] < 1 or J.shape[1] < 1:
            raise ValueError(f"strain.J_g must have shape (n_g, m), got {J.shape}")
        object.__setattr__(self, "J_g", J)
        object.__setattr__(self, "g_t", _array("strain.g_t", self.g_t, (J.shape[0],)))
        object.__setattr__(self, "g_rest", _array("strain.g_rest", self.g_rest, (J.shape[0],)))
        object.__setattr__(self, "s_max", _positive("strain.s_max", self.s_max))

    @property
    def n_g(self) -> int:
        return int(self.J_g.shape[0])


@dataclass(frozen=True)
class MPCProblem:
    """One cycle's data for the belief-weighted MPC of eq. (qp); millimetres throughout.

    Validated on construction: arrays finite and consistently shaped, weights and
    bounds positive, else ``ValueError`` naming the argument. The planner checks
    the shapes against its own ``(n_p, m)``.
    """

    p_t: FloatArray
    """Current target features ``p_t``, shape ``(n_p,)`` (mm)."""
    p_d: FloatArray
    """Desired target features ``p_d``, shape ``(n_p,)`` (mm)."""
    M: FloatArray
    """Belief-weighted local control Jacobian ``M_t = b_t(tau=1) mu_t(g_t) J_g``,
    shape ``(n_p, m)``."""
    offset: FloatArray
    """Grasper displacement from the grasp start, shape ``(m,)`` (mm)."""
    q_weight: float = 1.0
    """Tracking weight ``q`` in ``Q = q I`` (> 0)."""
    r_weight: float = 0.05
    """Effort weight ``r`` in ``R = r I`` (> 0); keeps the QP strictly convex when M = 0."""
    u_max: float = 5.0
    """Per-step command bound ``|u_k|_inf <= u_max`` (mm per cycle, > 0)."""
    workspace: float = 40.0
    """Half-width of the workspace box around the grasp start (mm, > 0)."""
    strain: StrainBound | None = field(default=None)
    """Optional proxy-strain bound; a 4-tuple ``(J_g, g_t, g_rest, s_max)`` is accepted."""

    def __post_init__(self) -> None:
        p_t = _array("p_t", self.p_t)
        if p_t.ndim != 1 or p_t.size < 1:
            raise ValueError(f"p_t must have shape (n_p,), got {p_t.shape}")
        n_p = p_t.shape[0]
        M = _array("M", self.M)
        if M.ndim != 2 or M.shape[0] != n_p or M.shape[1] < 1:
            raise ValueError(f"M must have shape (n_p, m) = ({n_p}, m), got {M.shape}")
        object.__setattr__(self, "p_t", p_t)
        object.__setattr__(self, "p_d", _array("p_d", self.p_d, (n_p,)))
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "offset", _array("offset", self.offset, (M.shape[1],)))
        for name in ("q_weight", "r_weight", "u_max", "workspace"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        s = self.strain
        if s is not None and not isinstance(s, StrainBound):
            if not isinstance(s, tuple | list) or len(s) != 4:
                raise ValueError("strain must be None, a StrainBound or (J_g, g_t, g_rest, s_max)")
            s = StrainBound(*s)
            object.__setattr__(self, "strain", s)
        if s is not None and s.J_g.shape[1] != M.shape[1]:
            raise ValueError(f"strain.J_g must have shape (n_g, {M.shape[1]}), got {s.J_g.shape}")

    @property
    def n_p(self) -> int:
        return int(self.p_t.shape[0])

    @property
    def m(self) -> int:
        return int(self.M.shape[1])

    @property
    def n_g(self) -> int:
        return 0 if self.strain is None else self.strain.n_g


def parameter_size(n_p: int, m: int, n_g: int = 0) -> int:
    """Length of :func:`flat_parameters`' vector."""
    size = 2 * n_p + n_p * m + m + 4
    return size + (n_g * m + 2 * n_g + 1 if n_g else 0)


def flat_parameters(problem: MPCProblem) -> FloatArray:
    """The parameter vector the CasADi models and the generated C take.

    Layout: ``[p_t (n_p), p_d (n_p), vec(M) (n_p*m, column-major), offset (m),
    q, r, u_max, workspace]``, then, with a strain bound,
    ``[vec(J_g) (n_g*m, column-major), g_t (n_g), g_rest (n_g), s_max]``.
    """
    parts = [
        problem.p_t,
        problem.p_d,
        problem.M.ravel(order="F"),
        problem.offset,
        np.array([problem.q_weight, problem.r_weight, problem.u_max, problem.workspace]),
    ]
    s = problem.strain
    if s is not None:
        parts += [s.J_g.ravel(order="F"), s.g_t, s.g_rest, np.array([s.s_max])]
    return np.concatenate(parts)


def prediction_matrices(M: FloatArray, horizon: int) -> tuple[FloatArray, FloatArray]:
    """``(Gamma, Phi)`` of eq. (qp) for the predictor of eq. (linear_predictor).

    ``p_hat_{t+k+1} = p_hat_{t+k} + M u_{t+k}`` stacked over ``k = 0..T-1`` gives
    ``P_hat = Phi p_t + Gamma u`` with ``Phi = 1_T (x) I_{n_p}`` (zero-input
    propagation) and ``Gamma`` block lower-triangular, block ``(k, j) = M`` for
    ``j <= k`` (the convolution matrix of M). Shapes ``(T n_p, T m)``, ``(T n_p, n_p)``.
    """
    n_p = M.shape[0]
    lower = np.tril(np.ones((horizon, horizon)))
    Gamma = np.asarray(np.kron(lower, M), dtype=np.float64)
    return Gamma, np.asarray(np.kron(np.ones((horizon, 1)), np.eye(n_p)), dtype=np.float64)


def constraint_bounds(problem: MPCProblem, horizon: int) -> tuple[FloatArray, FloatArray]:
    """Lower/upper bounds of the constraint rows ``A u`` of :func:`stack_qp`.

    Rows ``k*m..`` bound the cumulative displacement ``s_k = sum_{j<=k} u_j``
    (workspace, with the recovery funnel of the module docstring), rows after
    ``T m`` bound ``J_g s_k`` (strain). Shapes ``(T m + T n_g,)``.
    """
    m, T = problem.m, horizon
    o, W, umax = problem.offset, problem.workspace, problem.u_max
    steps = umax * np.arange(1, T + 1)[:, None]  # (T, 1): reach after k+1 steps
    hi = np.maximum(W, o - steps) - o
    lo = np.minimum(-W, o + steps) - o
    lbs, ubs = [lo.reshape(T * m)], [hi.reshape(T * m)]
    s = problem.strain
    if s is not None:
        a = s.g_t - s.g_rest
        recovery = np.minimum(np.maximum(np.abs(o) - W, 0.0), steps)  # (T, m)
        b = np.maximum(s.s_max, np.abs(a) + recovery @ np.abs(s.J_g).T)  # (T, n_g)
        lbs.append((-b - a).ravel())
        ubs.append((b - a).ravel())
    return np.concatenate(lbs), np.concatenate(ubs)


@dataclass(frozen=True)
class StackedQP:
    """``min 1/2 u'Hu + f'u  s.t.  lbx <= u <= ubx,  lb <= A u <= ub`` (u stacked, (T m,))."""

    H: FloatArray
    f: FloatArray
    A: FloatArray
    lb: FloatArray
    ub: FloatArray
    lbx: FloatArray
    ubx: FloatArray


def stack_qp(problem: MPCProblem, horizon: int) -> StackedQP:
    """Implements eq. (qp) of the paper, plus the toolkit's constraints.

    .. math::
        H = 2 (\\Gamma^T \\bar Q \\Gamma + \\bar R), \\qquad
        f = 2 \\Gamma^T \\bar Q (\\Phi p_t - P_d)

    with ``Q_bar = I_T (x) q I``, ``R_bar = I_T (x) r I`` and ``P_d = 1_T (x) p_d``
    (the constant term of the cost is dropped). ``A = [S; (I_T (x) J_g) S]`` with
    ``S`` the block lower-triangular cumulative sum; bounds from
    :func:`constraint_bounds`; ``lbx = -u_max``, ``ubx = u_max``.
    """
    T, m, n_p = horizon, problem.m, problem.n_p
    Gamma, Phi = prediction_matrices(problem.M, T)
    Qbar = problem.q_weight * np.eye(T * n_p)
    Rbar = problem.r_weight * np.eye(T * m)
    P_d = np.tile(problem.p_d, T)
    H = 2.0 * (Gamma.T @ Qbar @ Gamma + Rbar)
    f = 2.0 * Gamma.T @ Qbar @ (Phi @ problem.p_t - P_d)
    S = np.kron(np.tril(np.ones((T, T))), np.eye(m))
    if problem.strain is not None:
        S = np.vstack([S, np.kron(np.eye(T), problem.strain.J_g) @ S])
    A = np.asarray(S, dtype=np.float64)
    lb, ub = constraint_bounds(problem, T)
    box = np.full(T * m, problem.u_max)
    return StackedQP(H=H, f=f, A=A, lb=lb, ub=ub, lbx=-box, ubx=box)


def max_violation(problem: MPCProblem, u_sequence: FloatArray) -> float:
    """Largest violation (mm) of the box, workspace and strain rows by ``u_sequence`` (T, m)."""
    T = u_sequence.shape[0]
    box = float(np.max(np.abs(u_sequence))) - problem.u_max
    s = np.cumsum(u_sequence, axis=0).ravel()
    lb, ub = constraint_bounds(problem, T)
    rows = s
    if problem.strain is not None:
        rows = np.concatenate([s, (np.cumsum(u_sequence, axis=0) @ problem.strain.J_g.T).ravel()])
    return max(box, float(np.max(rows - ub)), float(np.max(lb - rows)), 0.0)


def project_to_bounds(problem: MPCProblem, u_sequence: FloatArray) -> FloatArray:
    """The last guard: clip to the command box and, step by step, to the workspace funnel.

    Greedy per step: ``u_k`` is clipped to ``[-u_max, u_max]`` intersected with what
    keeps ``offset + s_k`` inside the step-k workspace bounds. The funnel shrinks by
    at most ``u_max`` per step, so the intersection is never empty. (The strain rows
    are checked, not projected: the planner rejects a solution that violates them.)
    """
    T, m = u_sequence.shape
    lb, ub = constraint_bounds(problem, T)
    lo, hi = lb[: T * m].reshape(T, m), ub[: T * m].reshape(T, m)
    out = np.clip(u_sequence, -problem.u_max, problem.u_max)
    s = np.zeros(m)
    for k in range(T):
        low = np.maximum(-problem.u_max, lo[k] - s)
        high = np.minimum(problem.u_max, hi[k] - s)
        out[k] = np.minimum(np.maximum(out[k], low), high)
        s = s + out[k]
    # round-off in the funnel can leave an ulp outside the box: the box wins
    return np.clip(out, -problem.u_max, problem.u_max)
