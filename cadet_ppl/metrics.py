"""Task and inference metrics: e_t, DTR α_t, belief entropy, settlement, KL(L0 ‖ L2).

Feature vectors are the flattened 2-D feature points (x0, y0, x1, y1, ...), in
millimetres, as in :class:`cadet_ppl.plant.Observation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from cadet_ppl.config import CadetConfig

from cadet_ppl.proxy_response import ProxyResponse

Array = NDArray[np.float64]
DEFAULT_EPS_DTR_MM = 1e-6
"""ε_DTR (mm): the paper's "small positive constant"; its value is not given there."""


def _points(name: str, x: ArrayLike, dim: int) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] == 0 or a.shape[-1] % dim != 0:
        raise ValueError(
            f"{name}: expected flattened {dim}-D points of shape (..., {dim}·N_f), got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values (got NaN or inf)")
    return a.reshape(*a.shape[:-1], -1, dim)


def shape_error(p: ArrayLike, p_desired: ArrayLike, *, dim: int = 2) -> float | Array:
    """Target shape error e_t (§VI-C), mm.

    .. math:: e_t = \\frac{1}{N_f}\\sum_{i=1}^{N_f}\\|p_{i,t} - p_{i,d}\\|_2

    ``p``, ``p_desired``: (..., dim·N_f) flattened feature points. Returns a float
    for 1-D input, else an array of the leading shape.
    """
    P = _points("p", p, dim)
    D = _points("p_desired", p_desired, dim)
    if P.shape[-2:] != D.shape[-2:]:
        raise ValueError(
            f"p_desired: expected {P.shape[-2] * dim} values like p, got {D.shape[-2] * dim}"
        )
    e = np.linalg.norm(P - D, axis=-1).mean(axis=-1)
    return float(e) if e.ndim == 0 else e


def mean_displacement(d: ArrayLike, *, dim: int = 2) -> float | Array:
    """Mean feature displacement (1/N)·Σ_i ‖Δx_i‖₂ (mm): the numerator and denominator of α_t.

    ``d``: (..., dim·N) flattened displacements. Returns a float for 1-D input.
    """
    m = _mean_norm(_points("d", d, dim))
    return float(m) if m.ndim == 0 else m


def _mean_norm(points: Array) -> Array:
    return np.linalg.norm(points, axis=-1).mean(axis=-1)


def deformation_transmission_ratio(
    dp: ArrayLike, dg: ArrayLike, *, eps_dtr: float = DEFAULT_EPS_DTR_MM, dim: int = 2
) -> float | Array:
    """DTR α_t (§VII): mean target over mean proxy feature displacement.

    .. math::

        \\alpha_t = \\frac{\\frac{1}{N_p}\\sum_i \\|\\Delta p_{i,t}\\|_2}
                         {\\frac{1}{N_g}\\sum_j \\|\\Delta g_{j,t}\\|_2 + \\epsilon_{DTR}}

    ``dp`` (..., dim·N_p), ``dg`` (..., dim·N_g) flattened displacements (mm).
    """
    if not (eps_dtr > 0 and math.isfinite(eps_dtr)):
        raise ValueError(f"eps_dtr={eps_dtr!r}: expected a finite number > 0")
    P = _points("dp", dp, dim)
    G = _points("dg", dg, dim)
    if P.shape[:-2] != G.shape[:-2]:
        raise ValueError(
            f"dg: expected the same leading shape as dp {P.shape[:-2]}, got {G.shape[:-2]}"
        )
    a = _mean_norm(P) / (_mean_norm(G) + eps_dtr)
    return float(a) if a.ndim == 0 else a


dtr = deformation_transmission_ratio


def belief_entropy(probs: ArrayLike) -> float:
    """H(b) = −Σ_k b(k) log b(k) in nats (§III-B), with 0·log 0 = 0.

    ``probs``: (K,) non-negative, summing to 1 (to 1e-6).
    """
    b = np.asarray(probs, dtype=np.float64)
    if b.ndim != 1 or not np.all(np.isfinite(b)) or np.any(b < 0) or abs(b.sum() - 1) > 1e-6:
        raise ValueError(f"probs: expected a 1-D probability vector, got {b!r}")
    nz = b[b > 0]
    return float(-np.sum(nz * np.log(nz)))


def settlement_condition(
    e_t: float, u: ArrayLike, *, eps_p: float = 5.0, eps_u: float = 0.6
) -> bool:
    """Eq. (settlement_condition): e_t ≤ ε_p and ‖u*_t‖₂ ≤ ε_u (mm)."""
    u = np.asarray(u, dtype=np.float64)
    if not math.isfinite(e_t) or not np.all(np.isfinite(u)):
        return False
    return bool(e_t <= eps_p and float(np.linalg.norm(u)) <= eps_u)


@dataclass
class Settlement:
    """Counter n_s of Algorithm 1: settled once eq. (settlement_condition) held N_s cycles.

    Attributes:
        eps_p: ε_p (mm), target-shape threshold (paper: 5 mm).
        eps_u: ε_u (mm), Cartesian-command threshold (paper: 0.6 mm).
        n_cycles: N_s, the settlement window (paper: 20).
        count: n_s, consecutive cycles the condition has held.

    A non-finite e_t or command counts as "not settled" (resets the counter).
    """

    eps_p: float = 5.0
    eps_u: float = 0.6
    n_cycles: int = 20
    count: int = 0

    def __post_init__(self) -> None:
        for name in ("eps_p", "eps_u"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}: expected a finite number > 0 (mm)")
        if (
            not isinstance(self.n_cycles, int)
            or isinstance(self.n_cycles, bool)
            or self.n_cycles < 1
        ):
            raise ValueError(f"n_cycles={self.n_cycles!r}: expected an integer >= 1")

    @classmethod
    def from_config(cls, config: CadetConfig) -> Settlement:
        """From a :class:`cadet_ppl.config.CadetConfig` (settle_error_mm, ...)."""
        return cls(
            float(config.settle_error_mm),
            float(config.settle_command_mm),
            int(config.settle_cycles),
        )

    def update(self, e_t: float, u: ArrayLike) -> bool:
        """n_s ← n_s + 1 if the condition holds, else 0; returns n_s ≥ N_s."""
        if settlement_condition(e_t, u, eps_p=self.eps_p, eps_u=self.eps_u):
            self.count += 1
        else:
            self.count = 0
        return self.settled

    @property
    def settled(self) -> bool:
        return self.count >= self.n_cycles

    def reset(self) -> None:
        self.count = 0


def gaussian_kl(mean0: ArrayLike, cov0: ArrayLike, mean1: ArrayLike, cov1: ArrayLike) -> float:
    """KL(N(μ₀, Σ₀) ‖ N(μ₁, Σ₁)) in nats, the general formula.

    .. math::

        \\tfrac12\\big[\\mathrm{tr}(\\Sigma_1^{-1}\\Sigma_0) + (\\mu_1-\\mu_0)^\\top
        \\Sigma_1^{-1}(\\mu_1-\\mu_0) - d + \\log\\det\\Sigma_1 - \\log\\det\\Sigma_0\\big]
    """
    m0, m1 = np.asarray(mean0, dtype=np.float64), np.asarray(mean1, dtype=np.float64)
    S0, S1 = np.asarray(cov0, dtype=np.float64), np.asarray(cov1, dtype=np.float64)
    d = m0.shape[0]
    if m0.shape != (d,) or m1.shape != (d,) or S0.shape != (d, d) or S1.shape != (d, d):
        raise ValueError(
            f"mean0/mean1/cov0/cov1: expected shapes (d,), (d,), (d, d), (d, d); "
            f"got {m0.shape}, {m1.shape}, {S0.shape}, {S1.shape}"
        )
    for name, a in (("mean0", m0), ("mean1", m1), ("cov0", S0), ("cov1", S1)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: expected finite values (got NaN or inf)")
    try:
        L0, L1 = np.linalg.cholesky(S0), np.linalg.cholesky(S1)
    except np.linalg.LinAlgError:
        raise ValueError("cov0/cov1: expected positive-definite covariances") from None
    W = np.linalg.solve(L1, L0)
    z = np.linalg.solve(L1, m1 - m0)
    logdet = 2.0 * (np.sum(np.log(np.diag(L1))) - np.sum(np.log(np.diag(L0))))
    return float(0.5 * (np.sum(W * W) + z @ z - d + logdet))


def kl_decoupled_blocked(proxy: ProxyResponse, u: ArrayLike) -> float:
    """KL(L0 ‖ L2) at action u: the closed form of Proposition 1's proof (appendix).

    .. math::

        D_{KL}\\big(P(\\mathcal Y\\mid\\tau=0,u)\\,\\|\\,P(\\mathcal Y\\mid\\tau=2,u)\\big)
        = \\tfrac12(1-\\lambda_b)^2\\,\\|A_n u\\|^2_{\\Sigma_n^{-1}}

    (the Δp factors N(0, R_noise) of eqs. L=0 and L=2 are identical, so only
    P_n and P_stiff differ). It tends to 0 as u → 0 (observational
    indistinguishability under a passive, settling policy).
    """
    u = np.asarray(u, dtype=np.float64)
    if u.shape != (proxy.m,) or not np.all(np.isfinite(u)):
        raise ValueError(f"u: expected a finite action of shape ({proxy.m},), got {u.shape}")
    L = np.linalg.cholesky(proxy.Sigma_n)
    z = np.linalg.solve(L, proxy.nominal_mean(u))
    return float(0.5 * (1.0 - proxy.lambda_b) ** 2 * (z @ z))
