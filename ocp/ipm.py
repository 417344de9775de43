"""A dense primal-dual interior-point QP solver as a CasADi graph (C-code generatable).

Solves ``min ½ xᵀHx + fᵀx  s.t.  lb ≤ C x ≤ ub`` (every bound finite, lb ≤ ub) with
Mehrotra's predictor-corrector method on the inequalities ``G x ≤ h``,
``G = [C; −C]``, ``h = [ub; −lb]``, from an infeasible start (x = 0, slacks ≥ 1,
duals 1). Each iteration forms ``H + Cᵀ diag(w) C`` and solves it twice (CasADi's
``ldl``, which generates plain C); a fixed number of iterations is unrolled as calls
of one step function, and an iterate whose residuals are below :data:`FREEZE_TOL`
is kept as it is (the remaining iterations only check it), so that late
iterations cannot spoil a converged answer and cost little.

Why it exists: CasADi's active-set ``qrqp`` (the generated solver's other QP
stage) fails on many constrained QPs of eq. (qp) with strain rows, where more rows
than commands meet at a vertex (n_g > m rows per step): on seeded instances it
returned an error on 20–60 % of the constrained ones, whatever the formulation.
An interior-point method does not walk the active set, so degenerate vertices do
not stop it. Its answer is not exact: the caller checks the KKT residual.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

__all__ = ["ITERATIONS", "FREEZE_TOL", "STEP_FRACTION", "interior_point_qp", "stacked_rows"]

ITERATIONS = 30
"""Unrolled iterations (Mehrotra's method typically needs 10–20 here)."""
FREEZE_TOL = 1e-10
"""An iterate is final once its primal residual (mm), its dual residual relative to
``1 + |f|`` and μ are all below this: further steps only shrink μ and make the
Newton matrix ill-conditioned."""
STEP_FRACTION = 0.99
"""Fraction of the step to the boundary of s, z ≥ 0 that is taken."""


def _step_function(nx: int, nr: int, c_sp: ca.Sparsity) -> ca.Function:
    """One predictor-corrector iteration: (x, s, z, H, f, C, lb, ub) -> (x, s, z).

    Matrix operations on MX (loops in the generated C, not unrolled scalar code:
    the C stays small for any size), with C in its structural sparsity ``c_sp``
    (the identity, cumulative-sum and strain blocks are mostly zeros).
    """
    n = 2 * nr
    args = _symbols(nx, nr, c_sp)
    x, s, z, H, f, C, lb, ub = args
    r_d, r_p, mu = _residuals(*args)
    w = z / s
    M = H + C.T @ (ca.repmat(w[:nr] + w[nr:], 1, nx) * C)

    # the Newton system, with the complementarity residual r_c (s∘z − target):
    #   M dx = −r_d + Gᵀ(r_c/s − w∘r_p),  ds = −r_p − G dx,  dz = (−r_c − z∘ds)/s
    def direction(r_c: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        v = r_c / s - w * r_p
        dx = ca.solve(M, -r_d + C.T @ (v[:nr] - v[nr:]), "ldl")
        Cdx = C @ dx
        ds = -r_p - ca.vertcat(Cdx, -Cdx)
        dz = (-r_c - z * ds) / s
        return dx, ds, dz

    dx_a, ds_a, dz_a = direction(s * z)
    a_aff = ca.fmin(_max_step_mx(s, ds_a), _max_step_mx(z, dz_a))
    mu_aff = ca.dot(s + a_aff * ds_a, z + a_aff * dz_a) / n
    sigma = (mu_aff / mu) ** 3
    dx, ds, dz = direction(s * z + ds_a * dz_a - sigma * mu)
    alpha = STEP_FRACTION * ca.fmin(_max_step_mx(s, ds), _max_step_mx(z, dz))
    return ca.Function(
        "ipm_step",
        args,
        [x + alpha * dx, s + alpha * ds, z + alpha * dz],
        ["x", "s", "z", "H", "f", "C", "lb", "ub"],
        ["x_next", "s_next", "z_next"],
    )


def _converged_function(nx: int, nr: int, c_sp: ca.Sparsity) -> ca.Function:
    """(x, s, z, H, f, C, lb, ub) -> 1 when the iterate is final (:data:`FREEZE_TOL`)."""
    args = _symbols(nx, nr, c_sp)
    r_d, r_p, mu = _residuals(*args)
    scale = 1.0 + ca.norm_inf(args[4])  # 1 + |f|
    done = ca.fmax(ca.fmax(ca.norm_inf(r_p), ca.norm_inf(r_d) / scale), mu) < FREEZE_TOL
    return ca.Function("ipm_converged", args, [done])


def _symbols(nx: int, nr: int, c_sp: ca.Sparsity) -> list[ca.MX]:
    """The arguments (x, s, z, H, f, C, lb, ub) of the iteration's functions."""
    n = 2 * nr
    return [
        ca.MX.sym("x", nx),
        ca.MX.sym("s", n),
        ca.MX.sym("z", n),
        ca.MX.sym("H", nx, nx),
        ca.MX.sym("f", nx),
        ca.MX.sym("C", c_sp),
        ca.MX.sym("lb", nr),
        ca.MX.sym("ub", nr),
    ]


def _residuals(
    x: ca.MX, s: ca.MX, z: ca.MX, H: ca.MX, f: ca.MX, C: ca.MX, lb: ca.MX, ub: ca.MX
) -> tuple[ca.MX, ca.MX, ca.MX]:
    """Dual and primal residuals and μ of G x ≤ h, G = [C; −C], h = [ub; −lb]:
    r_d = Hx + f + Gᵀz, r_p = Gx + s − h, μ = sᵀz / (2 n_r)."""
    nr = C.shape[0]
    Cx = C @ x
    r_d = H @ x + f + C.T @ (z[:nr] - z[nr:])
    r_p = ca.vertcat(Cx + s[:nr] - ub, -Cx + s[nr:] + lb)
    return r_d, r_p, ca.dot(s, z) / (2 * nr)


def _max_step_mx(v: ca.MX, dv: ca.MX) -> ca.MX:
    """The largest α ≤ 1 with v + α dv ≥ 0 (v > 0)."""
    ratios = ca.if_else(dv < 0, v / (-dv), ca.MX.ones(v.shape[0]))
    return ca.fmin(1.0, ca.mmin(ratios))


def interior_point_qp(
    H: ca.MX, f: ca.MX, C: ca.MX, lb: ca.MX, ub: ca.MX, iterations: int = ITERATIONS
) -> tuple[ca.MX, ca.MX]:
    """``(x, lam)`` of ``min ½ xᵀHx + fᵀx, lb ≤ C x ≤ ub``; ``lam`` in CasADi's sign
    convention (positive at an active upper bound) for the rows of ``C``."""
    nx, nr = C.shape[1], C.shape[0]
    iteration = _iteration_function(nx, nr, C.sparsity())
    x = ca.MX.zeros(nx)
    s = ca.fmax(ca.vertcat(ub, -lb), 1.0)  # h − G·0, at least 1
    z = ca.MX.ones(2 * nr)
    for _ in range(iterations):
        x, s, z = iteration(x, s, z, H, f, C, lb, ub)
    return x, z[:nr] - z[nr:]


def _iteration_function(nx: int, nr: int, c_sp: ca.Sparsity) -> ca.Function:
    """A step, or the iterate unchanged once it is final (short-circuit: then only
    the residual check is evaluated). Built on its own symbols, so that the branches
    of the conditional hold one iteration, not the whole graph before it."""
    n = 2 * nr
    args = _symbols(nx, nr, c_sp)
    state = ca.vertcat(*args[:3])
    stepped = ca.vertcat(*_step_function(nx, nr, c_sp)(*args))
    final = _converged_function(nx, nr, c_sp)(*args)
    out = ca.if_else(final, state, stepped, True)
    return ca.Function("ipm_iteration", args, [out[:nx], out[nx : nx + n], out[nx + n :]])


def stacked_rows(qp: Any) -> ca.Function:
    """``p -> (H, f, C, lb, ub)`` of a :class:`~ocp.casadi_model.SymbolicQP`: its command
    box as the first rows of C (identity), then its rows A — the form
    :func:`interior_point_qp` takes."""
    nx = qp.H.shape[0]
    return ca.Function(
        "stacked_rows",
        [qp.p],
        [
            qp.H,
            qp.f,
            ca.vertcat(ca.SX.eye(nx), qp.A),
            ca.vertcat(qp.lbx, qp.lba),
            ca.vertcat(qp.ubx, qp.uba),
        ],
    )
