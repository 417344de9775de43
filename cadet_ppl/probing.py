"""Information-guided probing (§V-B, §V-C): candidates, scores and selection.

Implements the sample-based probe choice of eq. (sample_based_approx): N_c
candidate directions approximately orthogonal to the current task direction,
scaled to ε_probe (the boundary of U_probe of eq. eig_action), one score per
candidate under the predictive distribution of eq.
(probing_predictive_distribution), and the arg max. Three policies:

``eig``
    The paper's criterion: the entropy of the moment-matched Gaussian of the
    predictive mixture, ½ log det(2πe Σ̄) (:func:`moment_matched_entropy`). It
    ranks probes well, but it is a *score*, not an information quantity: it is
    a differential entropy of 𝒴 (its value depends on the units of 𝒴, mm), not
    nats of information about the mode τ: it can lie above H(b), which no
    information about τ can, or below 0. Despite the policy's name it is not an
    EIG; the information quantity is ``mi``.
``mi``
    Beyond the paper: a calibrated estimate of the true mutual information
    I(τ; 𝒴 | H_t, do(δu)) with τ enumerated (:func:`mutual_information`),
    always in [0, H(b)].
``random``
    The paper's ablation: a feasible probe drawn uniformly at random. With
    ``random_set="feasible_set"`` (the default, the paper's "uniformly sampled
    from the feasible probing set") a point uniform over the whole ball
    U_probe = {‖δu‖₂ ≤ ε_probe}: any direction, any magnitude up to ε_probe.
    With ``"candidates"`` one of the N_c information-gain candidates with
    equal probability (norm ε_probe, near-orthogonal to the task direction),
    which is distributed exactly as a single draw from the candidate
    distribution.

Candidate sampling ("approximately orthogonal", documented choice): with a
task direction d̂ every candidate is cos φ·w + sin φ·d̂ with w a unit vector
orthogonal to d̂ and φ ~ U(−θ, θ), θ = ``max_tilt_deg`` (default 15°), so
|cos∠(c, d̂)| ≤ sin θ. For m = 2 the orthogonal complement is the line ±d̂⊥;
w alternates between +d̂⊥ and −d̂⊥ (both signs always present). For m ≥ 3, w
is uniform on the unit sphere of the complement. Without a task direction
(None or zero) candidates are uniform on the unit sphere S^{m−1}. All
randomness comes from the ``numpy.random.Generator`` given to the Prober (or
to :func:`candidate_directions` / :func:`mutual_information`, which require one
too: there is no default seed, and anything else raises a ``ValueError``
naming ``rng``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.config import RANDOM_PROBES, require_int
from cadet_ppl.likelihood import N_MODES, CompiledLikelihood, gp_predictive_cov
from cadet_ppl.metrics import belief_entropy  # checked: a probability vector, else ValueError

__all__ = [
    "POLICIES",
    "ProbeChoice",
    "Prober",
    "belief_entropy",
    "candidate_directions",
    "moment_matched_entropy",
    "mutual_information",
    "mutual_information_bruteforce",
    "uniform_in_ball",
]

Array = NDArray[np.float64]
POLICIES = ("eig", "mi", "random")
LOG_2PI_E = math.log(2.0 * math.pi * math.e)


@dataclass(frozen=True)
class ProbeChoice:
    """The selected probe and what the selection saw.

    Attributes:
        u: (m,) the probe δu* (mm), ‖u‖ = ε_probe.
        score: the selected candidate's score: for ``eig`` the moment-matched
            differential entropy of 𝒴 (not information about τ), for ``mi`` the
            mutual information I(τ; 𝒴) in nats; NaN for ``random``.
        scores: (N_c,) every candidate's score, same meaning (NaN for ``random``).
        candidates: (N_c, m) the candidate probes (mm).
        policy: ``eig``, ``mi`` or ``random``.
        index: row of ``candidates`` that was chosen.
    """

    u: Array
    score: float
    scores: Array
    candidates: Array
    policy: str
    index: int


# --------------------------------------------------------------- validation
def _check_belief(belief_probs: Any) -> Array:
    b = np.asarray(belief_probs, dtype=float)
    if (
        b.shape != (N_MODES,)
        or not np.all(np.isfinite(b))
        or np.any(b < 0)
        or abs(float(b.sum()) - 1.0) > 1e-6
    ):
        raise ValueError(
            f"belief_probs: expected a probability vector of shape (3,) "
            f"(finite, >= 0, summing to 1), got {np.asarray(belief_probs)!r}"
        )
    return b / b.sum()


def _check_matrix(name: str, x: Any, shape: tuple[int, int], nonneg: bool = False) -> Array:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape (n_p={shape[0]}, n_g={shape[1]}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values (got NaN or inf)")
    if nonneg and np.any(a < 0):
        raise ValueError(f"{name}: expected non-negative variances")
    return a


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def _check_actions(U: Any, m: int) -> Array:
    a = np.asarray(U, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != m or not np.all(np.isfinite(a)):
        raise ValueError(
            f"U: expected finite probes of shape (N_c, m={m}), got {np.asarray(U).shape}"
        )
    return a


def _check_inputs(
    likelihood: CompiledLikelihood, belief_probs: Any, U: Any, mu_J: Any, var_J: Any
) -> tuple[Array, Array, Array, Array]:
    """The validated (b, U, μ_J, var_J) every scoring function starts from."""
    n_g, n_p = likelihood.proxy.n_g, likelihood.n_p
    return (
        _check_belief(belief_probs),
        _check_actions(U, likelihood.proxy.m),
        _check_matrix("mu_J", mu_J, (n_p, n_g)),
        _check_matrix("var_J", var_J, (n_p, n_g), nonneg=True),
    )


# --------------------------------------------------------------- candidates
def _check_task_direction(task_direction: Any, m: int) -> Array | None:
    """``task_direction`` as a float vector (None stays None); ValueError unless (m,) finite."""
    if task_direction is None:
        return None
    d = np.asarray(task_direction, dtype=float)
    if d.shape != (m,) or not np.all(np.isfinite(d)):
        raise ValueError(
            f"task_direction: expected None or a finite vector of shape "
            f"(m={m},), got {np.asarray(task_direction).shape}"
        )
    return d


def uniform_in_ball(m: int, rng: np.random.Generator) -> Array:
    """One point uniform over the unit ball of R^m: a uniform direction on S^{m−1}
    times a radius U^{1/m}, U ~ U(0, 1) (scaled by ε_probe, the random policy's draw
    from U_probe = {‖δu‖₂ ≤ ε_probe} of eq. eig_action)."""
    _check_rng(rng)
    require_int("m", m, 1)
    z = rng.standard_normal(m)
    while not np.linalg.norm(z) > 0.0:  # probability 0; keeps the direction defined
        z = rng.standard_normal(m)
    return z / np.linalg.norm(z) * rng.random() ** (1.0 / m)


def candidate_directions(
    m: int,
    n: int,
    task_direction: Array | None,
    rng: np.random.Generator,
    *,
    max_tilt_deg: float = 15.0,
) -> Array:
    """N_c unit directions approximately orthogonal to the task direction (§V-C).

    See the module docstring for the sampling scheme. Returns (n, m); a task
    direction of None or zero norm gives directions uniform on S^{m−1}. ``rng``
    must be a ``numpy.random.Generator`` (ValueError otherwise), ``m`` and ``n``
    integers ≥ 1 and ``max_tilt_deg`` in [0, 90].
    """
    _check_rng(rng)
    require_int("m", m, 1)
    require_int("n", n, 1)
    if not (isinstance(max_tilt_deg, (int, float, np.number)) and 0.0 <= max_tilt_deg <= 90.0):
        raise ValueError(f"max_tilt_deg={max_tilt_deg!r}: expected a number in [0, 90]")
    d = _check_task_direction(task_direction, m)
    if d is not None:
        nd = float(np.linalg.norm(d))
        d = d / nd if nd > 1e-12 else None
    if d is None:
        Z = rng.standard_normal((n, m))
        return Z / np.linalg.norm(Z, axis=1, keepdims=True)
    if m == 2:
        perp = np.array([-d[1], d[0]])
        W = np.where((np.arange(n) % 2 == 0)[:, None], perp, -perp)
    else:
        Z = rng.standard_normal((n, m))
        Z -= np.outer(Z @ d, d)
        W = Z / np.linalg.norm(Z, axis=1, keepdims=True)
    phi = rng.uniform(-1.0, 1.0, n) * math.radians(max_tilt_deg)
    C = np.cos(phi)[:, None] * W + np.sin(phi)[:, None] * d
    return C / np.linalg.norm(C, axis=1, keepdims=True)


# -------------------------------------------------------------------- eig
def moment_matched_entropy(
    likelihood: CompiledLikelihood, belief_probs: Array, U: Array, mu_J: Array, var_J: Array
) -> Array:
    """The paper's probe score: entropy of the moment-matched predictive Gaussian (§V-C).

    Implements eq. (sample_based_approx) with the moment matching of §V-C:

    .. math::

        H(\\mathcal Y\\mid\\delta u) \\approx \\tfrac12\\log\\det(2\\pi e\\,\\bar\\Sigma),\\quad
        \\bar\\Sigma = \\sum_k b(k)\\,[\\Sigma_k + (\\mu_k-\\bar\\mu)(\\mu_k-\\bar\\mu)^\\top],
        \\bar\\mu = \\sum_k b(k)\\,\\mu_k,

    with μ_k, Σ_k the exact mode-conditioned moments of 𝒴 = [Δg; Δp] under
    do(δu) (those of :meth:`CompiledLikelihood.predictive_moments`), vectorised
    over candidates.

    This is a *differential entropy of the responses 𝒴*, not an information
    quantity: its value depends on the units of 𝒴 (mm), it can be negative or
    exceed H(b), and it is not nats of information about the mode τ (nor an
    expected information gain, despite the ``eig`` policy's name). Use it only
    to rank probes. For the information a probe gives about τ,
    I(τ; 𝒴 | do(δu)) in nats and in [0, H(b)], use :func:`mutual_information`
    (the ``mi`` policy).

    Args:
        U: (N_c, m) candidate probes. belief_probs: (3,). mu_J, var_J: (n_p, n_g).

    Returns:
        (N_c,) scores: ½ log det(2πe Σ̄) in nats of differential entropy of 𝒴.
    """
    proxy = likelihood.proxy
    b, U, mu_J, var_J = _check_inputs(likelihood, belief_probs, U, mu_J, var_J)
    n_g, n_p = proxy.n_g, likelihood.n_p
    S, R, lam = proxy.Sigma_n, likelihood.R, float(proxy.lambda_b)
    b0, b1, b2 = b
    n = n_g + n_p
    # action-independent part: Σ_k b_k Σ_k without the Δg-dependent GP term's mean part
    SmT = S @ mu_J.T
    C0 = np.zeros((n, n))
    C0[:n_g, :n_g] = S
    C0[:n_g, n_g:] = b1 * SmT
    C0[n_g:, :n_g] = b1 * SmT.T
    # (Coupled's Δg-independent noise is likelihood.coupled_noise(μ_J): R, plus the
    # errors-in-variables term σ_e² μ_J μ_Jᵀ when enabled)
    C0[n_g:, n_g:] = R + b1 * (
        mu_J @ SmT + np.diag(var_J @ np.diag(S)) + (likelihood.coupled_noise(mu_J) - R)
    )
    # mean spread Σ_k b_k (μ_k − μ̄)(μ_k − μ̄)ᵀ: with μ_k = [λ_k a; 𝟙[k=1] μ_J a] it is
    # W ⊙ (y yᵀ), y = [a; μ_J a], W's blocks from α_k = λ_k − λ̄, β_k = 𝟙[k=1] − b_1
    a = U @ proxy.A_n.T  # (N_c, n_g) A_n δu
    y = np.concatenate([a, a @ mu_J.T], axis=1)  # (N_c, n)
    lam_k = np.array([1.0, 1.0, lam])
    alpha = lam_k - b @ lam_k
    beta = np.array([0.0, 1.0, 0.0]) - b1
    W = np.empty((n, n))
    W[:n_g, :n_g] = b @ (alpha * alpha)
    W[:n_g, n_g:] = W[n_g:, :n_g] = b @ (alpha * beta)
    W[n_g:, n_g:] = b @ (beta * beta)
    Sbar = C0[None] + W[None] * (y[:, :, None] * y[:, None, :])
    idx = np.arange(n_g, n)
    Sbar[:, idx, idx] += b1 * ((a * a) @ var_J.T)
    L = np.linalg.cholesky(Sbar)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    return 0.5 * (n * LOG_2PI_E + logdet)


# --------------------------------------------------------------------- mi
class _Mode1Cov:
    """Σ_p,1 = R₁ + diag(gp) for a batch of Δg (eq. L=1): whitening and log-dets.

    R₁ is :meth:`CompiledLikelihood.coupled_noise` (R, or R + σ_e² μ_J μ_Jᵀ)."""

    def __init__(self, R: Array, r_diag: bool, gp: Array) -> None:
        self.diag = r_diag
        if r_diag:
            self.v = np.diag(R) + gp  # (..., n_p)
            self.sd = np.sqrt(self.v)
            self.logdet = np.sum(np.log(self.v), axis=-1)
        else:
            cov = R + gp[..., :, None] * np.eye(R.shape[0])
            self.L = np.linalg.cholesky(cov)
            self.logdet = 2.0 * np.sum(np.log(np.diagonal(self.L, axis1=-2, axis2=-1)), -1)

    def quad(self, r: Array) -> Array:
        """rᵀ Σ_p,1⁻¹ r over the last axis."""
        if self.diag:
            return np.sum(r * r / self.v, axis=-1)
        z = np.linalg.solve(self.L, r[..., None])[..., 0]
        return np.sum(z * z, axis=-1)

    def colour(self, eps: Array) -> Array:
        """Σ_p,1^{1/2} ε (a draw of the target noise)."""
        if self.diag:
            return self.sd * eps
        return np.einsum("...ij,...j->...i", self.L, eps)


def _posterior_entropy(logl: Array, log_b: Array) -> Array:
    """H(τ | 𝒴) from per-hypothesis log-likelihoods (..., 3) (eq. bayes)."""
    z = logl + log_b
    # b_j = 0 gives z_j = −inf: floor it so that p_j z_j = 0·(−1e300) = 0 (0 log 0 = 0)
    zc = np.maximum(z - np.max(z, axis=-1, keepdims=True), -1e300)
    w = np.exp(zc)
    s = np.sum(w, axis=-1)
    return np.log(s) - np.sum(w * zc, axis=-1) / s


def mutual_information(
    likelihood: CompiledLikelihood,
    belief_probs: Array,
    U: Array,
    mu_J: Array,
    var_J: Array,
    *,
    n_samples: int = 64,
    rng: np.random.Generator,
) -> Array:
    """Calibrated I(τ; 𝒴 | H_t, do(δu)) for each candidate (eq. eig_action; beyond the paper).

    .. math::

        I = H(b) - \\sum_k b(k)\\,\\mathbb E_{\\mathcal Y\\sim\\mathcal L(\\cdot\\mid k,\\delta u)}
        \\big[H(\\tau\\mid\\mathcal Y)\\big],\\qquad
        p(\\tau\\mid\\mathcal Y) \\propto b(\\tau)\\,\\mathcal L(\\mathcal Y\\mid\\tau,\\delta u),

    τ enumerated, 𝒴 drawn exactly from each mode's model (Δg ~ N(λ_k A_n δu, Σ_n),
    Δp | Δg from eqs. L=0..2, the Δg-dependent Σ_p,1 of eq. L=1 included),
    the posterior evaluated with the exact log-likelihoods of eqs. (L=0)–(L=2).
    Monte Carlo stratified over k, Rao–Blackwellised over τ, with antithetic
    common random numbers shared by all candidates and modes (so candidate
    differences are precise). Each term lies in [0, log 3]; the estimate is
    clipped to [0, H(b)], the range of the true value.

    Args:
        U: (N_c, m) probes. n_samples: draws per mode (rounded up to even).
        rng: source of the common random numbers: a ``numpy.random.Generator``
            (required, no default seed; as for :class:`Prober`, anything else,
            None included, raises a ValueError naming ``rng``).

    Returns:
        (N_c,) estimates in nats.
    """
    b, U, mu_J, var_J = _check_inputs(likelihood, belief_probs, U, mu_J, var_J)
    _check_rng(rng)
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 2:
        raise ValueError(f"n_samples={n_samples!r}: expected an integer >= 2")
    return _mutual_information(
        likelihood, _noise_factors(likelihood), b, U, mu_J, var_J, int(n_samples), rng
    )


def _mutual_information(
    likelihood: CompiledLikelihood,
    cache: dict[str, Any],
    b: Array,
    U: Array,
    mu_J: Array,
    var_J: Array,
    n_samples: int,
    rng: np.random.Generator,
) -> Array:
    n_g, n_p = likelihood.proxy.n_g, likelihood.n_p
    half = (int(n_samples) + 1) // 2
    eg = rng.standard_normal((half, n_g))
    ep = rng.standard_normal((half, n_p))
    eg, ep = np.vstack([eg, -eg]), np.vstack([ep, -ep])  # (S, ·), antithetic
    expected_h = _expected_posterior_entropy(likelihood, cache, b, U, mu_J, var_J, eg, ep)
    h_b = belief_entropy(b)
    return np.clip(h_b - expected_h, 0.0, h_b)


def _noise_factors(likelihood: CompiledLikelihood) -> dict[str, Any]:
    """Cholesky factors of Σ_n and R and their inverses (once per Prober)."""
    L_n = np.linalg.cholesky(likelihood.proxy.Sigma_n)
    L_R = np.linalg.cholesky(likelihood.R)
    return {
        "L_n": L_n,
        "L_n_inv": np.linalg.inv(L_n),
        "L_R": L_R,
        "L_R_inv": np.linalg.inv(L_R),
        "r_diag": likelihood.R_is_diagonal,
    }


def _expected_posterior_entropy(
    likelihood: CompiledLikelihood,
    cache: dict[str, Any],
    b: Array,
    U: Array,
    mu_J: Array,
    var_J: Array,
    eg: Array,
    ep: Array,
) -> Array:
    """Σ_k b_k mean_s H(τ | 𝒴_ks) for given standard-normal draws eg (S, n_g), ep (S, n_p).

    𝒴_ks is mode k's response to each probe built from draw s; returns (N_c,).
    """
    proxy, R = likelihood.proxy, likelihood.R
    R1 = likelihood.coupled_noise(mu_J)
    lam = (1.0, 1.0, float(proxy.lambda_b))
    r_diag = cache["r_diag"]
    a = U @ proxy.A_n.T  # (C, n_g) nominal mean A_n δu
    w = a @ cache["L_n_inv"].T  # L_n⁻¹ a
    ww = np.sum(w * w, axis=1)  # (C,)
    e = eg @ cache["L_n"].T  # (S, n_g) Σ_n^{1/2} ε_g
    ew = eg @ w.T  # (S, C)  ε_g · L_n⁻¹ a
    noise_R = ep * np.sqrt(np.diag(R)) if r_diag else ep @ cache["L_R"].T  # (S, n_p)
    aJ = a @ mu_J.T  # (C, n_p)
    eJ = e @ mu_J.T  # (S, n_p)
    gp_a2 = (a * a) @ var_J.T  # (C, n_p)
    gp_e2 = (e * e) @ var_J.T  # (S, n_p)
    gp_ae = np.matmul(e[None], (a[:, :, None] * var_J.T[None]))  # (C, S, n_p)
    logdet_R = 2.0 * float(np.sum(np.log(np.diag(cache["L_R"]))))
    ep2 = np.sum(ep * ep, axis=1)  # (S,)
    with np.errstate(divide="ignore"):
        log_b = np.log(b)
    expected_h = np.zeros(U.shape[0])
    covs: dict[float, _Mode1Cov] = {}
    for k in range(N_MODES):
        if b[k] == 0.0:
            continue
        lk = lam[k]
        if lk not in covs:  # Σ_p,1(Δg) at Δg = λ_k a + e
            gp = lk * lk * gp_a2[:, None] + 2.0 * lk * gp_ae + gp_e2[None]
            covs[lk] = _Mode1Cov(R1, r_diag and likelihood.eiv_var == 0.0, gp)
        cov1 = covs[lk]
        mean_p1 = lk * aJ[:, None] + eJ[None]  # μ_J Δg, (C, S, n_p)
        logl = np.empty((U.shape[0], eg.shape[0], N_MODES))
        # proxy factor, up to terms common to all hypotheses (|ε_g|², log det Σ_n)
        for j in range(N_MODES):
            cj = lk - lam[j]
            logl[..., j] = -0.5 * (2.0 * cj * ew.T + cj * cj * ww[:, None])
        if k == 1:  # Δp = μ_J Δg + Σ_p,1^{1/2} ε_p
            dp = mean_p1 + cov1.colour(ep[None])
            q_null = np.sum((dp @ cache["L_R_inv"].T) ** 2, axis=-1)
            t_null = -0.5 * (q_null + logdet_R)
            t_one = -0.5 * (ep2[None] + cov1.logdet)
        else:  # Δp = R^{1/2} ε_p
            t_null = np.broadcast_to(-0.5 * (ep2 + logdet_R)[None], mean_p1.shape[:2])
            t_one = -0.5 * (cov1.quad(noise_R[None] - mean_p1) + cov1.logdet)
        logl[..., 0] += t_null
        logl[..., 1] += t_one
        logl[..., 2] += t_null
        expected_h += b[k] * np.mean(_posterior_entropy(logl, log_b), axis=1)
    return expected_h


def mutual_information_bruteforce(
    likelihood: CompiledLikelihood,
    belief_probs: Array,
    u: Array,
    mu_J: Array,
    var_J: Array,
    *,
    method: str = "quadrature",
    n_nodes: int = 40,
    n_samples: int = 20000,
    rng: np.random.Generator | None = None,
) -> float:
    """Reference I(τ; 𝒴 | do(u)) for one probe, via :meth:`CompiledLikelihood.log_likelihoods`.

    .. math::

        I = \\sum_k b(k) \\int \\mathcal L(y\\mid k,u)
        \\log\\frac{\\mathcal L(y\\mid k,u)}{\\sum_j b(j)\\,\\mathcal L(y\\mid j,u)}\\,dy

    ``quadrature``: tensor-product Gauss–Hermite over the standard-normal noise
    (ε_g, ε_p) of each mode (n_nodes^(n_g+n_p) points, so only for
    n_g + n_p ≤ 4); accurate to ~1e-6 with the default nodes on smooth small
    cases. ``sample``: plain ancestral Monte Carlo with ``n_samples`` draws of
    (τ, 𝒴) from ``rng`` (a ``numpy.random.Generator``; None, the default, means
    ``numpy.random.default_rng(0)``). Slow (a Python loop over points): for tests.
    """
    proxy = likelihood.proxy
    b, U1, mu_J, var_J = _check_inputs(likelihood, belief_probs, u, mu_J, var_J)
    if U1.shape[0] != 1:
        raise ValueError(f"u: expected one probe of shape (m={U1.shape[1]},), got {U1.shape}")
    require_int("n_nodes", n_nodes, 1)
    require_int("n_samples", n_samples, 1)
    if method not in ("quadrature", "sample"):
        raise ValueError(f"method={method!r}: expected 'quadrature' or 'sample'")
    if rng is not None:
        _check_rng(rng)
    u = U1[0]
    n_g, n_p = proxy.n_g, likelihood.n_p
    L_n = np.linalg.cholesky(proxy.Sigma_n)
    L_R = np.linalg.cholesky(likelihood.R)
    mean_g = proxy.nominal_mean(u)
    scales = proxy.mode_scales()
    with np.errstate(divide="ignore"):
        log_b = np.log(b)

    def draw(k: int, eps: Array) -> tuple[Array, Array]:
        dg = scales[k] * mean_g + L_n @ eps[:n_g]
        if k == 1:
            L1 = np.linalg.cholesky(
                likelihood.coupled_noise(mu_J) + np.diag(gp_predictive_cov(var_J, dg))
            )
            return dg, mu_J @ dg + L1 @ eps[n_g:]
        return dg, L_R @ eps[n_g:]

    def log_ratio(k: int, dg: Array, dp: Array) -> float:
        ll = likelihood.log_likelihoods(u, dg, dp, mu_J, var_J)
        z = ll + log_b
        zmax = np.max(z)
        return float(ll[k] - (zmax + np.log(np.sum(np.exp(z - zmax)))))

    if method == "quadrature":
        d = n_g + n_p
        if d > 4:
            raise ValueError(f"method='quadrature': expected n_g + n_p <= 4, got {d}")
        x, wq = np.polynomial.hermite_e.hermegauss(int(n_nodes))
        wq = wq / wq.sum()
        grids = np.meshgrid(*([x] * d), indexing="ij")
        nodes = np.stack([gr.ravel() for gr in grids], axis=1)
        wts = np.prod(np.meshgrid(*([wq] * d), indexing="ij"), axis=0).ravel()
        total = 0.0
        for k in range(N_MODES):
            if b[k] == 0.0:
                continue
            vals = np.array([log_ratio(k, *draw(k, e)) for e in nodes])
            total += b[k] * float(wts @ vals)
        return total
    rng = np.random.default_rng(0) if rng is None else rng  # method == "sample"
    ks = rng.choice(N_MODES, size=int(n_samples), p=b)
    eps = rng.standard_normal((int(n_samples), n_g + n_p))
    return float(np.mean([log_ratio(k, *draw(k, e)) for k, e in zip(ks, eps)]))


# ------------------------------------------------------------------ Prober
class Prober:
    """Selects δu* over N_c candidates (eqs. eig_action, sample_based_approx).

    Args:
        likelihood: the compiled mode-conditioned likelihoods (P_n, P_stiff, R).
        n_candidates: N_c (paper: 12).
        magnitude: ε_probe (mm; paper: 5). Candidates lie on ‖δu‖ = ε_probe.
        policy: ``eig`` (paper), ``mi`` (calibrated information) or ``random``.
        rng: the only source of randomness (candidates, MC draws, random choice).
        max_tilt_deg: θ, largest deviation from orthogonality to the task direction.
        n_mc: Monte Carlo draws per mode for ``mi`` (64: a standard error of
            ~0.01–0.03 nat per candidate; differences between candidates are
            much more precise, the draws being common to all of them).
        random_set: what ``random`` draws from: ``feasible_set`` (default, the
            paper's: uniform over the ball ‖δu‖ ≤ ε_probe) or ``candidates``
            (one of the N_c candidates); see the module docstring.
    """

    def __init__(
        self,
        likelihood: CompiledLikelihood,
        *,
        n_candidates: int = 12,
        magnitude: float = 5.0,
        policy: str = "eig",
        rng: np.random.Generator,
        max_tilt_deg: float = 15.0,
        n_mc: int = 64,
        random_set: str = "feasible_set",
    ) -> None:
        if not isinstance(likelihood, CompiledLikelihood):
            raise ValueError(
                f"likelihood: expected a CompiledLikelihood, got {type(likelihood).__name__}"
            )
        require_int("n_candidates", n_candidates, 1)
        mag = float(magnitude) if isinstance(magnitude, (int, float, np.floating)) else math.nan
        if not (math.isfinite(mag) and mag > 0):
            raise ValueError(f"magnitude={magnitude!r}: expected a finite number > 0 (mm)")
        if policy not in POLICIES:
            raise ValueError(f"policy={policy!r}: expected one of {', '.join(POLICIES)}")
        _check_rng(rng)
        tilt = float(max_tilt_deg)
        if not (0.0 <= tilt <= 90.0):
            raise ValueError(f"max_tilt_deg={max_tilt_deg!r}: expected a number in [0, 90]")
        require_int("n_mc", n_mc, 2)
        if random_set not in RANDOM_PROBES:
            raise ValueError(
                f"random_set={random_set!r}: expected one of {', '.join(RANDOM_PROBES)}"
            )
        if likelihood.proxy.m < 2:
            raise ValueError(
                f"likelihood: expected an action dimension m >= 2, got m={likelihood.proxy.m}"
            )
        self.likelihood = likelihood
        self.n_candidates = int(n_candidates)
        self.magnitude = mag
        self.policy = policy
        self.rng = rng
        self.max_tilt_deg = tilt
        self.n_mc = int(n_mc)
        self.random_set = random_set
        self._factors = _noise_factors(likelihood)

    @property
    def m(self) -> int:
        return self.likelihood.proxy.m

    def candidates(self, task_direction: Array | None) -> Array:
        """(N_c, m) candidate probes of norm ε_probe."""
        return self.magnitude * candidate_directions(
            self.m, self.n_candidates, task_direction, self.rng, max_tilt_deg=self.max_tilt_deg
        )

    def scores(
        self, belief_probs: Array, U: Array, mu_J: Array, var_J: Array, policy: str | None = None
    ) -> Array:
        """(N_c,) scores of the probes ``U`` under ``policy`` (default: the Prober's).

        ``eig``: :func:`moment_matched_entropy` (a differential entropy of 𝒴, not
        information about τ); ``mi``: :func:`mutual_information` (nats); ``random``: NaN.
        """
        pol = self.policy if policy is None else policy
        if pol == "eig":
            return moment_matched_entropy(self.likelihood, belief_probs, U, mu_J, var_J)
        if pol == "mi":
            n_g, n_p = self.likelihood.proxy.n_g, self.likelihood.n_p
            return _mutual_information(
                self.likelihood,
                self._factors,
                _check_belief(belief_probs),
                _check_actions(U, self.m),
                _check_matrix("mu_J", mu_J, (n_p, n_g)),
                _check_matrix("var_J", var_J, (n_p, n_g), nonneg=True),
                self.n_mc,
                self.rng,
            )
        if pol == "random":
            return np.full(_check_actions(U, self.m).shape[0], np.nan)
        raise ValueError(f"policy={policy!r}: expected one of {', '.join(POLICIES)}")

    def select(
        self, belief_probs: Array, mu_J: Array, var_J: Array, task_direction: Array | None = None
    ) -> ProbeChoice:
        """δu* = argmax over the candidates of the policy's score (eq. sample_based_approx).

        Args:
            belief_probs: (3,) the current mode belief b_t.
            mu_J, var_J: (n_p, n_g) GP posterior mean and element variances at g_t.
            task_direction: (m,) current task direction in action space, or None.
        """
        if self.policy == "random":
            _check_belief(belief_probs)
            n_g, n_p = self.likelihood.proxy.n_g, self.likelihood.n_p
            _check_matrix("mu_J", mu_J, (n_p, n_g))
            _check_matrix("var_J", var_J, (n_p, n_g), nonneg=True)
            if self.random_set == "feasible_set":
                _check_task_direction(task_direction, self.m)  # unused, but checked alike
                U, i = self.magnitude * uniform_in_ball(self.m, self.rng)[None], 0
            else:
                U = self.candidates(task_direction)
                i = int(self.rng.integers(self.n_candidates))
            s = np.full(U.shape[0], np.nan)
        else:
            U = self.candidates(task_direction)
            s = self.scores(belief_probs, U, mu_J, var_J)
            i = int(np.argmax(s))
        return ProbeChoice(
            u=U[i].copy(), score=float(s[i]), scores=s, candidates=U, policy=self.policy, index=i
        )
