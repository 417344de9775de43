"""Closed-form mode-conditioned likelihoods and predictive moments (§IV-C, §V-B).

This is the ``compiled`` path: plain numpy with factorisations precomputed once
per trial (Σ_n's Cholesky factor and log-determinant). The Pyro model in
:mod:`cadet_ppl.scm` is the source of truth; tests check this module against
Pyro's enumeration to 1e-9.

Notation (docstrings map symbols): ``u`` (m,) action, ``dg`` = Δg (n_g,),
``dp`` = Δp (n_p,), ``mu_J`` = μ_t(g_t) (n_p, n_g) GP posterior mean of the
adhesion Jacobian, ``var_J`` (n_p, n_g) its element-wise posterior variances,
``R`` = R_noise (n_p, n_p), ``eiv_var`` = σ_e² (mm²) the optional
errors-in-variables variance of each measured Δg coordinate (0: the paper).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.proxy_response import ProxyResponse

Array = NDArray[np.float64]
LOG_2PI = math.log(2.0 * math.pi)
N_MODES = 3
MODE_NAMES = ("decoupled", "coupled", "blocked")


def gp_predictive_cov(var_J: Array, dg: Array) -> Array:
    """Σ^GP_p(Δg) = Cov[J_adh Δg | D_t] under independent element-wise GPs (eq. L=1).

    With independent J_ij ~ N(μ_ij, σ²_ij), Cov[(JΔg)_i, (JΔg)_k] =
    δ_ik Σ_j σ²_ij Δg_j², so the covariance is diagonal. Returns the diagonal,
    shape (..., n_p), for ``dg`` of shape (..., n_g).
    """
    return (np.asarray(dg) ** 2) @ np.asarray(var_J).T


class CompiledLikelihood:
    """Mode-conditioned log-likelihoods of eqs. (L=0), (L=1), (L=2).

    Implements, for τ ∈ {0, 1, 2} and λ = (1, 1, λ_b):

    .. math::

        \\log\\mathcal L(\\mathcal Y\\mid\\tau,u) =
        \\log\\mathcal N(\\Delta g; \\lambda_\\tau A_n u, \\Sigma_n)
        + \\log\\mathcal N(\\Delta p; \\mathbb 1[\\tau=1]\\mu_J\\Delta g, \\Sigma_{p,\\tau}),

    with Σ_p,1 = Σ^GP_p(Δg) + R_noise and Σ_p,0 = Σ_p,2 = R_noise.
    Factorisations of Σ_n and R are computed once here.

    ``eiv_var`` = σ_e² > 0 (a departure; 0 is the paper's eq. L=1) treats the
    measured Δg as the true proxy response plus tracking noise N(0, σ_e² I),
    which eq. L=1 feeds through the Jacobian: Σ_p,1 gains σ_e² μ_J μ_Jᵀ (the
    errors-in-variables term; see :meth:`coupled_noise`).
    """

    def __init__(self, proxy: ProxyResponse, R: Array, eiv_var: float = 0.0) -> None:
        eiv_var = float(eiv_var)
        if not (np.isfinite(eiv_var) and eiv_var >= 0.0):
            raise ValueError(f"eiv_var={eiv_var!r}: expected a finite variance >= 0 (mm²)")
        self.eiv_var = eiv_var
        R = np.asarray(R, dtype=float)
        n_p = R.shape[0] if R.ndim == 2 else -1
        if R.ndim != 2 or R.shape != (n_p, n_p) or not np.all(np.isfinite(R)):
            raise ValueError(f"R: expected a finite square (n_p, n_p) covariance, got {R.shape}")
        try:
            self._L_R = np.linalg.cholesky(0.5 * (R + R.T))
        except np.linalg.LinAlgError:
            raise ValueError("R: expected a positive-definite covariance") from None
        self.proxy = proxy
        self.R = 0.5 * (R + R.T)
        self.R_is_diagonal = bool(np.count_nonzero(self.R - np.diag(np.diag(self.R))) == 0)
        self._L_n = np.linalg.cholesky(proxy.Sigma_n)
        self._logdet_n = 2.0 * float(np.sum(np.log(np.diag(self._L_n))))
        self._logdet_R = 2.0 * float(np.sum(np.log(np.diag(self._L_R))))
        self.scales = proxy.mode_scales()
        # Speed (the controller calls log_likelihoods every cycle): precompute the
        # inverse Cholesky factors once, so each call is a few mat-vecs instead of
        # triangular solves. W_n = L_n⁻¹, so ‖Δg − λ A_n u‖²_{Σ_n⁻¹} = ‖W_n Δg − λ (W_n A_n) u‖².
        eye_g = np.eye(self._L_n.shape[0])
        self._W_n = np.linalg.solve(self._L_n, eye_g)
        self._WA = self._W_n @ proxy.A_n
        self._W_R = np.linalg.solve(self._L_R, np.eye(self._L_R.shape[0]))
        self._r_diag = np.diag(self.R).copy()
        self._inv_r_diag = 1.0 / self._r_diag
        self._const_g = self._logdet_n + self._L_n.shape[0] * LOG_2PI
        self._const_R = self._logdet_R + self.n_p * LOG_2PI
        self._lam_b = float(self.scales[2])

    @property
    def n_p(self) -> int:
        return int(self.R.shape[0])

    def coupled_noise(self, mu_J: Array) -> Array:
        """The Δg-independent part of Σ_p,1: R_noise + σ_e² μ_J μ_Jᵀ (just R for σ_e = 0).

        With Δg measured as Δg* + ε, ε ~ N(0, σ_e² I), the Coupled residual
        Δp − μ_J Δg carries −μ_J ε (to first order; σ_e² σ²_ij terms dropped).
        """
        if self.eiv_var == 0.0:
            return self.R
        mu_J = np.asarray(mu_J, dtype=float)
        return self.R + self.eiv_var * (mu_J @ mu_J.T)

    def target_null(self, dp: Array) -> float:
        """log N(Δp; 0, R): the target factor of Decoupled and Blocked (eqs. L=0, L=2)."""
        zp = self._W_R @ np.asarray(dp, dtype=float)
        return float(-0.5 * (zp @ zp + self._const_R))

    def log_likelihoods(self, u: Array, dg: Array, dp: Array, mu_J: Array, var_J: Array) -> Array:
        """Per-mode log-likelihoods, shape (3,), for one observation (eq. bayes input).

        Args: ``u`` (m,), ``dg`` (n_g,), ``dp`` (n_p,), ``mu_J`` and ``var_J``
        (n_p, n_g). No input validation here (the hot path); callers validate.
        """
        u = np.asarray(u, dtype=float)
        dg = np.asarray(dg, dtype=float)
        dp = np.asarray(dp, dtype=float)
        # proxy factor: N(Δg; λ_τ A_n u, Σ_n), whitened by W_n = L_n⁻¹
        zg = self._W_n @ dg
        zm = self._WA @ u
        z0 = zg - zm
        z2 = zg - self._lam_b * zm
        lg0 = -0.5 * (float(z0 @ z0) + self._const_g)
        lg2 = -0.5 * (float(z2 @ z2) + self._const_g)
        # target factor for τ = 1: N(Δp; μ_J Δg, Σ^GP(Δg) + R)
        resid = dp - np.asarray(mu_J) @ dg
        gp_diag = (dg * dg) @ np.asarray(var_J).T
        if self.R_is_diagonal and self.eiv_var == 0.0:
            # target factor for τ = 0, 2: N(Δp; 0, R) with diagonal R
            lp_null = -0.5 * (float((dp * dp) @ self._inv_r_diag) + self._const_R)
            v = self._r_diag + gp_diag
            lp1 = -0.5 * (
                float(np.sum(resid * resid / v)) + float(np.sum(np.log(v))) + self.n_p * LOG_2PI
            )
        else:
            lp_null = self.target_null(dp)
            L1 = np.linalg.cholesky(self.coupled_noise(mu_J) + np.diag(gp_diag))
            z1 = np.linalg.solve(L1, resid)
            lp1 = -0.5 * (
                float(z1 @ z1) + 2.0 * float(np.sum(np.log(np.diag(L1)))) + self.n_p * LOG_2PI
            )
        return np.array([lg0 + lp_null, lg0 + lp1, lg2 + lp_null])

    def log_likelihoods_batch(
        self, u: Array, dg: Array, dp: Array, mu_J: Array, var_J: Array
    ) -> Array:
        """Per-mode log-likelihoods for N observations at once, shape (N, 3).

        ``u`` (N, m), ``dg`` (N, n_g), ``dp`` (N, n_p); ``mu_J``/``var_J`` either
        (n_p, n_g) shared by all steps or (N, n_p, n_g). Same values as N calls of
        :meth:`log_likelihoods` (the replay of Algorithm 1).
        """
        u = np.atleast_2d(np.asarray(u, dtype=float))
        dg = np.atleast_2d(np.asarray(dg, dtype=float))
        dp = np.atleast_2d(np.asarray(dp, dtype=float))
        mu_J = np.asarray(mu_J, dtype=float)
        var_J = np.asarray(var_J, dtype=float)
        zg = dg @ self._W_n.T
        zm = u @ self._WA.T
        z0 = zg - zm
        z2 = zg - self._lam_b * zm
        lg0 = -0.5 * (np.sum(z0 * z0, axis=1) + self._const_g)
        lg2 = -0.5 * (np.sum(z2 * z2, axis=1) + self._const_g)
        zp = dp @ self._W_R.T
        lp_null = -0.5 * (np.sum(zp * zp, axis=1) + self._const_R)
        if mu_J.ndim == 2:
            resid = dp - dg @ mu_J.T
            gp_diag = (dg * dg) @ var_J.T
            R1 = self.coupled_noise(mu_J)
        else:
            resid = dp - np.einsum("kij,kj->ki", mu_J, dg)
            gp_diag = np.einsum("kij,kj->ki", var_J, dg * dg)
            R1 = self.R + self.eiv_var * np.einsum("kij,klj->kil", mu_J, mu_J)
        cov1 = R1 + gp_diag[:, :, None] * np.eye(self.n_p)
        L1 = np.linalg.cholesky(cov1)
        z1 = np.linalg.solve(L1, resid[:, :, None])[:, :, 0]
        lp1 = -0.5 * (
            np.sum(z1 * z1, axis=1)
            + 2.0 * np.sum(np.log(np.diagonal(L1, axis1=1, axis2=2)), axis=1)
            + self.n_p * LOG_2PI
        )
        return np.stack([lg0 + lp_null, lg0 + lp1, lg2 + lp_null], axis=1)

    def predictive_moments(self, u: Array, mu_J: Array, var_J: Array) -> tuple[Array, Array]:
        """Mean and covariance of 𝒴 = [Δg; Δp] under do(u) for each mode (§V-B, §V-C).

        Returns ``means`` (3, n_g + n_p) and ``covs`` (3, n, n). Modes 0 and 2 are
        exactly Gaussian. Mode 1 is Gaussian in Δg and conditionally Gaussian in
        Δp with a Δg-dependent covariance; its moments are exact:
        Cov[Δp] = μ_J Σ_n μ_Jᵀ + E[Σ^GP(Δg)] + R with
        E[Δg_j²] = (A_n u)_j² + (Σ_n)_jj, and Cov[Δg, Δp] = Σ_n μ_Jᵀ
        (R is :meth:`coupled_noise` when ``eiv_var`` > 0).
        """
        mean_g = self.proxy.nominal_mean(u)
        mu_J = np.asarray(mu_J, dtype=float)
        S = self.proxy.Sigma_n
        n_g, n_p = mean_g.shape[0], self.n_p
        n = n_g + n_p
        means = np.zeros((N_MODES, n))
        covs = np.zeros((N_MODES, n, n))
        for k in (0, 2):
            means[k, :n_g] = self.scales[k] * mean_g
            covs[k, :n_g, :n_g] = S
            covs[k, n_g:, n_g:] = self.R
        means[1, :n_g] = mean_g
        means[1, n_g:] = mu_J @ mean_g
        e_dg2 = mean_g**2 + np.diag(S)
        covs[1, :n_g, :n_g] = S
        covs[1, :n_g, n_g:] = S @ mu_J.T
        covs[1, n_g:, :n_g] = mu_J @ S
        covs[1, n_g:, n_g:] = (
            mu_J @ S @ mu_J.T + np.diag(e_dg2 @ np.asarray(var_J).T) + self.coupled_noise(mu_J)
        )
        return means, covs


def pooled_window_log_likelihoods(
    likelihood: CompiledLikelihood,
    us: Array,
    dgs: Array,
    dps: Array,
    prior_var: float,
    noise_rows: Array | None = None,
) -> Array:
    """Per-mode log-likelihoods (3,) of a whole window of responses, the Coupled one pooled.

    ``initial_evidence = "pooled"`` (a departure; Algorithm 1 scores each
    response on its own): for the N_0 initial responses, Decoupled and Blocked
    keep the product of their per-response likelihoods (eqs. L=0, L=2), but the
    Coupled target factor is the marginal likelihood of the *whole* window under
    one unknown linear response Δp_k = B u_k + ε_k, ε_k ~ N(0, R), with every
    element of B ~ N(0, ``prior_var``) (B = J_adh A_n: the window sees the
    adhesion Jacobian only through the m grasper axes). With y = vec(ΔP)
    (probe-major), y ~ N(0, I_N ⊗ R + s² (U Uᵀ) ⊗ I_{n_p}). Per-response
    scoring draws J from the prior afresh each time, so the evidence for one
    consistent, small transmission never adds up; pooled, it does.

    ``noise_rows`` (N, N; None: independent responses, as in eqs. L=0–L=2) is
    the correlation T of the noise across the window's responses
    (``pooled_noise = "frame_differences"``: :func:`frame_difference_rows`). It
    then replaces the independent target factor of every mode: Decoupled and
    Blocked score the window's Δp as N(0, T ⊗ R), Coupled as above with T ⊗ R.

    Args: ``us`` (N, m), ``dgs`` (N, n_g), ``dps`` (N, n_p); ``prior_var`` > 0.
    """
    U = np.atleast_2d(np.asarray(us, dtype=float))
    DG = np.atleast_2d(np.asarray(dgs, dtype=float))
    DP = np.atleast_2d(np.asarray(dps, dtype=float))
    n, n_p = DP.shape
    if U.shape[0] != n or DG.shape[0] != n or n_p != likelihood.n_p:
        raise ValueError(
            f"us, dgs, dps: expected (N, m), (N, n_g), (N, {likelihood.n_p}) with one N, "
            f"got {U.shape}, {DG.shape}, {DP.shape}"
        )
    s2 = float(prior_var)
    if not (math.isfinite(s2) and s2 > 0.0):
        raise ValueError(f"prior_var={prior_var!r}: expected a finite number > 0")
    zero = np.zeros((n_p, DG.shape[1]))
    per = likelihood.log_likelihoods_batch(U, DG, DP, zero, zero)  # J = 0: [D, D, B]
    lp_null = np.array([likelihood.target_null(dp) for dp in DP])
    if noise_rows is not None and np.shape(noise_rows) != (n, n):
        raise ValueError(f"noise_rows: expected ({n}, {n}), got {np.shape(noise_rows)}")
    pooled = linear_response_log_evidence(U, DP, likelihood.R, s2, noise_rows)
    out = per.sum(axis=0)
    out[1] = out[1] - float(lp_null.sum()) + pooled
    if noise_rows is not None:
        null = linear_response_log_evidence(U, DP, likelihood.R, 0.0, noise_rows)
        out[[0, 2]] = out[[0, 2]] - float(lp_null.sum()) + null
    return out


def frame_difference_rows(adjacent: Array) -> Array:
    """The noise correlation T (N, N) of N responses that are differences of tracked frames.

    A response Δp_k = p_{k+1} − p_k with independent frame noise of variance
    σ² has variance 2σ² (the R of eq. L=0), and consecutive responses share a
    frame: their noise covariance is −σ² = −R/2. ``adjacent`` (N − 1,) bools:
    response k + 1 starts at the frame response k ends at (the controller: the
    buffered responses came from consecutive cycles). T = I with −½ on those
    off-diagonal pairs.
    """
    adj = np.asarray(adjacent, dtype=bool).reshape(-1)
    off = -0.5 * adj.astype(float)
    return np.eye(adj.size + 1) + np.diag(off, 1) + np.diag(off, -1)


def linear_response_log_evidence(
    X: Array, DP: Array, R: Array, prior_var: float, noise_rows: Array | None = None
) -> float:
    """log N(vec ΔP; 0, T ⊗ R + s² (X Xᵀ) ⊗ I_{n_p}): the evidence for one linear response.

    ΔP (N, n_p) = X Bᵀ + E with every element of B ~ N(0, ``prior_var`` = s²)
    and noise rows E_k ~ N(0, R) whose correlation across the N responses is
    ``noise_rows`` = T (N, N; None: independent, T = I). vec is probe-major
    (``DP.ravel()``). X = U gives the pooled Coupled factor of
    :func:`pooled_window_log_likelihoods`; s² = 0 the null (noise-only) evidence.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    DP = np.atleast_2d(np.asarray(DP, dtype=float))
    n, n_p = DP.shape
    T = np.eye(n) if noise_rows is None else np.asarray(noise_rows, dtype=float)
    K = np.kron(T, np.asarray(R, dtype=float)) + float(prior_var) * np.kron(X @ X.T, np.eye(n_p))
    L = np.linalg.cholesky(K)
    z = np.linalg.solve(L, DP.ravel())
    return -0.5 * (float(z @ z) + 2.0 * float(np.sum(np.log(np.diag(L)))) + n * n_p * LOG_2PI)


class CoupledResponseEvidence:
    """The sequential Coupled predictive of one unknown linear response Δp = B u + ε.

    Bayesian linear regression of each target coordinate on the action, with
    every element of B ~ N(0, ``prior_var``) and ε ~ N(0, R) for a *diagonal*
    R; :meth:`log_predictive` is log p(Δp_t | u_t, all responses so far),
    :meth:`update` adds a response. The product of the predictives over a window
    is :func:`pooled_window_log_likelihoods`'s Coupled target factor (chain
    rule; a test). ``coupled_evidence = "sequential"`` scores every response
    with it in place of eq. L=1's GP term, so the evidence for one consistent
    transmission keeps adding up after the initial window too.
    """

    def __init__(self, m: int, R: Array, prior_var: float) -> None:
        R = np.asarray(R, dtype=float)
        if R.ndim != 2 or np.count_nonzero(R - np.diag(np.diag(R))) or np.any(np.diag(R) <= 0):
            raise ValueError("R: expected a diagonal positive-definite covariance")
        s2 = float(prior_var)
        if not (math.isfinite(s2) and s2 > 0.0):
            raise ValueError(f"prior_var={prior_var!r}: expected a finite number > 0")
        self.m, self.r, self.prior_var = int(m), np.diag(R).copy(), s2
        self.G = np.zeros((self.m, self.m))  # Σ u uᵀ
        self.H = np.zeros((self.m, len(self.r)))  # Σ u Δpᵀ
        self.n = 0

    def _posterior(self) -> tuple[Array, Array]:
        """Posterior means (n_p, m) and covariances (n_p, m, m) of the rows b_i of B."""
        eye = np.eye(self.m) / self.prior_var
        P = eye[None] + self.G[None] / self.r[:, None, None]
        S = np.asarray(np.linalg.inv(P), dtype=np.float64)
        mean = np.asarray(np.einsum("iab,bi->ia", S, self.H / self.r[None, :]), dtype=np.float64)
        return mean, S

    def log_predictive(self, u: Array, dp: Array) -> float:
        u = np.asarray(u, dtype=float)
        dp = np.asarray(dp, dtype=float)
        mean, S = self._posterior()
        v = self.r + np.einsum("a,iab,b->i", u, S, u)
        resid = dp - mean @ u
        return float(-0.5 * (np.sum(resid * resid / v) + np.sum(np.log(v)) + len(v) * LOG_2PI))

    def update(self, u: Array, dp: Array) -> None:
        u = np.asarray(u, dtype=float)
        self.G += np.outer(u, u)
        self.H += np.outer(u, np.asarray(dp, dtype=float))
        self.n += 1
