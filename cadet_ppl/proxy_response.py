"""The nominal proxy response P_n and the blocked response P_stiff (§IV-C).

Implements the paper's locally initialised proxy-response model:

.. math::

    P_n(\\Delta g \\mid u) = \\mathcal N(\\Delta g;\\ A_n u,\\ \\Sigma_n), \\qquad
    P_{stiff}(\\Delta g \\mid u) = \\mathcal N(\\Delta g;\\ \\lambda_b A_n u,\\ \\Sigma_n),

with ``A_n`` fitted by least squares to the N_0 buffered ``(u_k, Δg_k)`` pairs
and ``Σ_n`` the covariance of the residuals ``Δg_k − A_n u_k``.

Departure from the paper (documented): the mean-removed residuals of N_0 = 10
paired probes (d, −d) in m = 2 have rank at most N_0 − m − 1 = 7, so with
n_g ≥ 8 the empirical residual covariance is singular, so ``Σ_n`` is Ledoit–Wolf-shrunk
towards its diagonal and every eigenvalue is floored at ``variance_floor``
(mm²). With enough pairs and ``shrinkage=0`` the paper's plain empirical
covariance is reachable (``fit_proxy_response(..., shrinkage=0.0,
variance_floor=0.0)`` raises if that covariance is singular).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

DEFAULT_VARIANCE_FLOOR_MM2 = 0.01
"""Floor on Σ_n's eigenvalues (mm²): 0.1 mm standard deviation, about the
tracking-noise level of sim2d and of the paper's endoscope features."""


@dataclass(frozen=True)
class ProxyResponse:
    """A fitted nominal proxy response.

    Attributes:
        A_n: (n_g, m) least-squares proxy-response matrix (mm per mm).
        Sigma_n: (n_g, n_g) residual covariance (mm²), symmetric positive definite.
        lambda_b: blocked attenuation λ_b in (0, 1) used by P_stiff (eq. L=2).
        shrinkage: the Ledoit–Wolf intensity that was applied (0 = none).
        n_pairs: number of pairs the fit used.
    """

    A_n: Array
    Sigma_n: Array
    lambda_b: float
    shrinkage: float = 0.0
    n_pairs: int = 0

    def __post_init__(self) -> None:
        A = np.asarray(self.A_n, dtype=float)
        S = np.asarray(self.Sigma_n, dtype=float)
        if A.ndim != 2:
            raise ValueError(f"A_n: expected a 2-D array (n_g, m), got shape {A.shape}")
        if S.shape != (A.shape[0], A.shape[0]):
            raise ValueError(f"Sigma_n: expected shape {(A.shape[0],) * 2}, got {S.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(S))):
            raise ValueError("A_n/Sigma_n: expected finite values (got NaN or inf)")
        if not np.allclose(S, S.T, atol=1e-10 * max(1.0, float(np.abs(S).max()))):
            raise ValueError("Sigma_n: expected a symmetric matrix")
        try:
            np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            raise ValueError("Sigma_n: expected a positive-definite covariance") from None
        if not (0.0 < float(self.lambda_b) < 1.0):
            raise ValueError(f"lambda_b={self.lambda_b!r}: expected a number in (0, 1)")
        object.__setattr__(self, "A_n", A)
        object.__setattr__(self, "Sigma_n", 0.5 * (S + S.T))

    @property
    def n_g(self) -> int:
        return int(self.A_n.shape[0])

    @property
    def m(self) -> int:
        return int(self.A_n.shape[1])

    def mode_scales(self) -> Array:
        """λ_τ for τ = 0, 1, 2: (1, 1, λ_b) — the proxy-response scale per mode."""
        return np.array([1.0, 1.0, float(self.lambda_b)])

    def nominal_mean(self, u: Array) -> Array:
        """μ_n(u) = A_n u; ``u`` of shape (..., m) gives (..., n_g)."""
        return np.asarray(u, dtype=float) @ self.A_n.T

    def with_lambda_b(self, lambda_b: float) -> ProxyResponse:
        """The same P_n with another attenuation factor (the λ_b sweep)."""
        return ProxyResponse(self.A_n, self.Sigma_n, lambda_b, self.shrinkage, self.n_pairs)


def _ledoit_wolf_to_diagonal(resid: Array) -> tuple[Array, float]:
    """Ledoit–Wolf shrinkage of the residual covariance towards its diagonal.

    Returns (shrunk covariance, intensity in [0, 1]). The intensity is the
    standard estimate  Σ_{i≠j} Var(s_ij) / Σ_{i≠j} s_ij²  (clipped to [0, 1]),
    computed from the residuals themselves.
    """
    n = resid.shape[0]
    X = resid - resid.mean(axis=0, keepdims=True)
    S = X.T @ X / n
    off = ~np.eye(S.shape[0], dtype=bool)
    denom = float(np.sum(S[off] ** 2))
    if denom <= 0.0:
        return np.diag(np.diag(S)), 1.0
    outer = np.einsum("ki,kj->kij", X, X)
    var_sij = np.sum((outer - S) ** 2, axis=0) / n**2
    intensity = float(np.clip(np.sum(var_sij[off]) / denom, 0.0, 1.0))
    shrunk = (1.0 - intensity) * S + intensity * np.diag(np.diag(S))
    return shrunk, intensity


def fit_proxy_response(
    u: Array,
    dg: Array,
    lambda_b: float = 0.4,
    *,
    shrinkage: float | None = None,
    variance_floor: float = DEFAULT_VARIANCE_FLOOR_MM2,
    unbiased: bool = False,
) -> ProxyResponse:
    """Fit P_n (and so P_stiff) from buffered pairs (§IV-C).

    Args:
        u: (N, m) actions (mm).
        dg: (N, n_g) proxy responses Δg (mm).
        lambda_b: λ_b for P_stiff, in (0, 1).
        shrinkage: Ledoit–Wolf intensity towards the diagonal; ``None`` estimates
            it from the data, 0 keeps the empirical covariance (the paper).
        variance_floor: lower bound on Σ_n's eigenvalues (mm²); 0 disables it.
        unbiased: divide the residuals' scatter by N − m − 1 (the degrees of
            freedom left after the m-parameter fit and the mean) instead of N:
            the empirical covariance (False, the paper's words) is biased low by
            (N − m − 1)/N, ≈ 0.7 at N_0 = 10, m = 2. Before shrinkage and floor.

    Raises:
        ValueError: too few pairs (N < m + 1, or m + 2 when ``unbiased``),
            rank-deficient actions, NaN/inf,
            mismatched shapes, λ_b outside (0, 1), or a singular Σ_n with no floor.
    """
    u = np.asarray(u, dtype=float)
    dg = np.asarray(dg, dtype=float)
    if u.ndim != 2:
        raise ValueError(f"u: expected shape (N, m), got {u.shape}")
    if dg.ndim != 2 or dg.shape[0] != u.shape[0]:
        raise ValueError(f"dg: expected shape (N={u.shape[0]}, n_g), got {dg.shape}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(dg))):
        raise ValueError("u/dg: expected finite values (got NaN or inf)")
    n, m = u.shape
    need = m + 1 + int(unbiased)  # residual degrees of freedom >= 1
    if n < need:
        raise ValueError(f"u: too few pairs ({n}); need at least {need}")
    if np.linalg.matrix_rank(u) < m:
        raise ValueError(f"u: actions are rank-deficient (rank < m = {m}); probe more directions")
    if not (0.0 < lambda_b < 1.0):
        raise ValueError(f"lambda_b={lambda_b!r}: expected a number in (0, 1)")
    if variance_floor < 0 or not np.isfinite(variance_floor):
        raise ValueError(f"variance_floor={variance_floor!r}: expected a finite number >= 0")
    # A_n = argmin ||U A^T - ΔG||_F  (least squares, §IV-C)
    At, *_ = np.linalg.lstsq(u, dg, rcond=None)
    A_n = At.T
    resid = dg - u @ At
    if shrinkage is None:
        S, intensity = _ledoit_wolf_to_diagonal(resid)
    else:
        if not (0.0 <= shrinkage <= 1.0):
            raise ValueError(f"shrinkage={shrinkage!r}: expected a number in [0, 1] or None")
        X = resid - resid.mean(axis=0, keepdims=True)
        S0 = X.T @ X / n
        S = (1.0 - shrinkage) * S0 + shrinkage * np.diag(np.diag(S0))
        intensity = float(shrinkage)
    if unbiased:
        S = S * (n / (n - m - 1))
    S = 0.5 * (S + S.T)
    if variance_floor > 0:
        w, V = np.linalg.eigh(S)
        S = (V * np.maximum(w, variance_floor)) @ V.T
        S = 0.5 * (S + S.T)
    return ProxyResponse(
        A_n=np.asarray(A_n, dtype=np.float64),
        Sigma_n=S,
        lambda_b=float(lambda_b),
        shrinkage=intensity,
        n_pairs=n,
    )


def estimate_target_noise(us: ArrayLike, dps: ArrayLike, floor_mm: float) -> Array:
    """R_noise estimated from the N_0 initial responses (``target_noise_source="initial_probes"``).

    Returns σ̂² I, floored at ``floor_mm``², with σ̂² the per-coordinate variance
    of one target response Δp — what eq. (L=0) calls the effective
    target-response noise (tracking noise of two frames plus physiological
    motion). Two estimators, both blind to the mode:

    * **Opposite pairs** (the controller's initial probes come as (d, −d)):
      for consecutive responses to u and −u the linear part cancels, so
      Δp_k + Δp_{k+1} = p_{k+2} − p_k is pure noise with the variance of one
      Δp. Used when at least two such pairs are in the buffer. It holds for any
      mode, and a pair taken in one mode is unaffected by a different mode in
      another pair (a buffer that mixes modes — the GP-contamination
      experiment — does not inflate R).
    * **Otherwise** the pooled residual variance of a least-squares fit
      Δp ≈ B u over the buffer, ‖ΔP − U Bᵀ‖²_F / (n_p (N − m)).

    Args: ``us`` (N, m) actions, ``dps`` (N, n_p) target responses, N > m.
    Returns: (n_p, n_p) isotropic covariance (mm²).
    """
    U = np.asarray(us, dtype=float)
    P = np.asarray(dps, dtype=float)
    if U.ndim != 2 or P.ndim != 2 or U.shape[0] != P.shape[0]:
        raise ValueError(
            "us, dps: expected (N, m) and (N, n_p) arrays with the same N, "
            f"got {U.shape}, {P.shape}"
        )
    n, m = U.shape
    if n <= m:
        raise ValueError(f"us: need more responses than action dimensions, got N={n}, m={m}")
    if not (np.all(np.isfinite(U)) and np.all(np.isfinite(P))):
        raise ValueError("us, dps: expected finite values")
    if not (math.isfinite(floor_mm) and floor_mm > 0):
        raise ValueError(f"floor_mm={floor_mm!r}: expected a finite number > 0 (mm)")
    sums = []
    k = 0
    while k + 1 < n:
        scale = max(float(np.linalg.norm(U[k])), 1e-12)
        if float(np.linalg.norm(U[k] + U[k + 1])) <= 1e-6 * scale:
            sums.append(P[k] + P[k + 1])
            k += 2
        else:
            k += 1
    if len(sums) >= 2:
        S = np.asarray(sums)
        var = float(np.sum(S * S)) / S.size
    else:
        B, *_ = np.linalg.lstsq(U, P, rcond=None)
        resid = P - U @ B
        var = float(np.sum(resid * resid)) / (P.shape[1] * (n - m))
    return np.eye(P.shape[1]) * max(var, floor_mm**2)
