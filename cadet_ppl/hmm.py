"""The SCM over a whole trial: a sticky hidden Markov model of the mode (offline).

The online filter of §V-A (eq. bayes) treats the mode as locally persistent and
conditions only on the past. Offline, with the whole log at hand, the natural
model is the SCM of §IV unrolled over the logged cycles with the mode a Markov
chain:

.. math::

    \\tau_0 &\\sim \\mathrm{Categorical}(1/3, 1/3, 1/3),\\qquad
    \\tau_t \\mid \\tau_{t-1} \\sim \\mathrm{Categorical}(T[\\tau_{t-1}]),\\quad
    T = (1-\\tfrac32\\varepsilon) I + \\tfrac{\\varepsilon}{2} \\mathbf 1\\mathbf 1^\\top,\\\\
    \\mathcal Y_t \\mid \\tau_t, u_t &\\sim
    \\mathcal L(\\mathcal Y_t \\mid \\tau_t, u_t)
    \\quad\\text{(eqs. L=0, L=1, L=2)},

i.e. stay with probability 1 − ε and move to each other mode with ε/2 (the
same T as :meth:`cadet_ppl.belief.ModeBelief.transition_matrix`).

What this module provides:

* :func:`responses_from_log` — the responses 𝒴_t = (g_{t+1} − g_t, p_{t+1} − p_t)
  to u_t of a trial log, with P_n fitted from the first N_0 probe cycles exactly
  as the controller does (:func:`cadet_ppl.proxy_response.fit_proxy_response`
  with the log's λ_b and Σ_n settings ``sigma_n_shrinkage``,
  ``sigma_n_floor_mm2``, ``sigma_n_unbiased``), and the offline coupling
  (μ_J, var_J) of :func:`estimate_coupling`. The Coupled emission is eq. L=1's
  form: a log's errors-in-variables term (``eiv_noise_mm`` > 0) is not in it;
* :func:`emission_log_likelihoods` — log L(𝒴_t | τ=k, u_t) for all cycles at once,
  built from :func:`cadet_ppl.scm.proxy_response_dist` and
  :func:`cadet_ppl.scm.target_response_dist`, differentiable in λ_b and R_noise;
* :func:`forward_backward` — exact filtering/smoothing marginals and the log
  marginal likelihood in torch (log space);
* :func:`hmm_model` — the same HMM as a Pyro model (``pyro.markov`` over the
  cycles, τ_t enumerated in parallel, the per-cycle block
  :func:`cadet_ppl.scm.observe_step`), for ``TraceEnum_ELBO``,
  ``infer_discrete`` and :func:`pyro_smoothed_marginals`; tests check the two
  paths agree.

Offline coupling (documented choice; the log does not store the GP): one
constant Jacobian per trial, the Bayesian linear regression of Δp on Δg over the
cycles weighted by the online filter's Coupled probability, with the
controller GP's prior J_ij ~ N(0, s²) (s² = 0.25, :mod:`cadet_ppl.jacobian_gp`)
and noise R_noise. μ_J is the posterior mean; var_J one element-wise variance,
moment-matched to the posterior predictive variance of J Δg on those cycles
(:func:`estimate_coupling`) and floored at ``var_floor`` (0.01, the GP's
local-estimate noise) so the state dependence of the true J_adh(g) that a constant cannot
capture is absorbed as predictive variance in eq. (L=1). With no Coupled
evidence it falls back to the GP prior (μ_J = 0, var_J = s²), as the
controller does before its GP has data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from numpy.typing import NDArray
from pyro import poutine
from pyro.ops.indexing import Vindex

from cadet_ppl import scm
from cadet_ppl.config import require_int
from cadet_ppl.plant import MAX_FEATURE_MM
from cadet_ppl.proxy_response import (
    DEFAULT_VARIANCE_FLOOR_MM2,
    ProxyResponse,
    fit_proxy_response,
)
from cadet_ppl.trial_log import KINDS, TrialLog, load_trial

Array = NDArray[np.float64]
Tensor = torch.Tensor
DTYPE = torch.float64
N_MODES = 3
DEFAULT_N_INITIAL = 10
COUPLING_PRIOR_VAR = 0.25
"""s²: prior variance of each J element (mm/mm)², the controller GP's default."""
COUPLING_VAR_FLOOR = 0.01
"""Floor on var_J (mm/mm)²: the GP's local-estimate noise (std 0.1)."""


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class TrialResponses:
    """The responses of one logged trial, ready for the HMM.

    Attributes (T = number of responses = cycles − 1):
        u: (T, m) command u_t (mm).
        dg: (T, n_g) Δg_t = g_{t+1} − g_t (mm); 0 where not ``valid``.
        dp: (T, n_p) Δp_t = p_{t+1} − p_t (mm); 0 where not ``valid``.
        valid: (T,) the response is finite (non-finite features are skipped, as
            the controller skips them: that cycle's likelihood is 1).
        kind: (T,) 0 probe, 1 task, 2 hold (of cycle t).
        filter_belief: (T, 3) the online filter's P(τ_t | 𝒴_0..𝒴_t), i.e. the
            logged ``belief`` of row t + 1; NaN where ``filter_valid`` is False.
        filter_valid: (T,) t ≥ N_0 − 1: the controller only updates its belief
            once P_n is fitted (the N_0 buffered responses are replayed at once).
        true_mode: (T,) ground truth of response t (``true_mode`` of row t + 1,
            the mode reported with the observation that ends the response), −1
            unknown; None when the log has no such column.
        proxy: P_n / P_stiff fitted from the first N_0 responses (λ_b of the log).
        mu_J, var_J: (n_p, n_g) the offline coupling (module docstring).
        n_initial: N_0.
        target_noise_mm: the log's R_noise scale (config), used for the coupling fit.
        source: where the log came from (for messages).
    """

    u: Array
    dg: Array
    dp: Array
    valid: NDArray[np.bool_]
    kind: NDArray[np.int64]
    filter_belief: Array
    filter_valid: NDArray[np.bool_]
    true_mode: NDArray[np.int64] | None
    proxy: ProxyResponse
    mu_J: Array
    var_J: Array
    n_initial: int
    target_noise_mm: float
    source: str = ""

    def __len__(self) -> int:
        return int(self.u.shape[0])

    @property
    def n_g(self) -> int:
        return int(self.dg.shape[1])

    @property
    def n_p(self) -> int:
        return int(self.dp.shape[1])


POSITIVE_CONFIG = ("target_noise_mm", "lambda_b")
"""Logged config values read here that must be > 0 (a noise of 0 made the emission
log-likelihoods divide by zero)."""


def _config_value(log: TrialLog, name: str, default: Any, kind: type = float) -> Any:
    """``summary.json``'s ``config.<name>`` (``default`` when absent), checked to be a
    ``kind`` (int: an integer; float: a finite number)."""
    src = str(log.path) if log.path is not None else "trial log"
    cfg = log.summary.get("config") if isinstance(log.summary, dict) else None
    if cfg is not None and not isinstance(cfg, dict):
        raise ValueError(f"{src}: summary.json: config: expected an object, got {cfg!r}")
    if not isinstance(cfg, dict) or cfg.get(name) is None:
        return default
    v = cfg[name]
    number = isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind is int:
        ok, what = number and isinstance(v, int), "an integer"
    elif name in POSITIVE_CONFIG:
        ok, what = number and np.isfinite(v) and v > 0, "a finite number > 0"
    else:
        ok, what = number and np.isfinite(v), "a finite number"
    if not ok:
        raise ValueError(f"{src}: summary.json: config.{name}={v!r}: expected {what}")
    return v


def _sigma_n_options(log: TrialLog, src: str) -> dict[str, Any]:
    """The logged Σ_n settings as :func:`fit_proxy_response` arguments (a log written
    before they were recorded ran the defaults)."""
    cfg = log.summary.get("config") if isinstance(log.summary, dict) else None
    cfg = cfg if isinstance(cfg, dict) else {}
    shrink = cfg.get("sigma_n_shrinkage", "ledoit_wolf")
    if shrink not in ("ledoit_wolf", "none"):
        raise ValueError(
            f"{src}: summary.json: config.sigma_n_shrinkage={shrink!r}: "
            "expected 'ledoit_wolf' or 'none'"
        )
    unbiased = cfg.get("sigma_n_unbiased", False)
    if not isinstance(unbiased, bool):
        raise ValueError(
            f"{src}: summary.json: config.sigma_n_unbiased={unbiased!r}: expected true or false"
        )
    floor = _config_value(log, "sigma_n_floor_mm2", DEFAULT_VARIANCE_FLOOR_MM2)
    if floor < 0:
        raise ValueError(
            f"{src}: summary.json: config.sigma_n_floor_mm2={floor!r}: expected a number >= 0"
        )
    return {
        "shrinkage": None if shrink == "ledoit_wolf" else 0.0,
        "variance_floor": float(floor),
        "unbiased": unbiased,
    }


def responses_from_log(
    log: TrialLog | str | Path,
    *,
    n_initial: int | None = None,
    lambda_b: float | None = None,
    target_noise_mm: float | None = None,
    coupling_var_floor: float = COUPLING_VAR_FLOOR,
) -> TrialResponses:
    """Extract the responses of a trial log and fit P_n as the controller does (§IV-C).

    Args:
        log: a :class:`~cadet_ppl.trial_log.TrialLog` or a trial directory.
        n_initial: N_0; default the log's ``config.n_initial_probes`` (else 10).
        lambda_b: λ_b of P_stiff; default the log's config (else 0.4).
        target_noise_mm: R_noise scale for the coupling fit; default the log's config
            (else 0.3 mm).
        coupling_var_floor: floor on var_J (see :func:`estimate_coupling`). The
            default absorbs the state dependence of a real J_adh(g); for data with a
            truly constant J it inflates the Coupled variance and so biases an
            R_noise estimate low — use a small floor (e.g. 1e-4) there.

    Raises:
        ValueError: not a trial log, wrong column shapes, too few cycles (need at
            least N_0 + 2), or the first N_0 cycles are not finite probe responses.
    """
    if not isinstance(log, TrialLog):
        p = Path(log)
        if not p.is_dir():
            raise ValueError(f"{p}: no such trial directory")
        log = load_trial(p)
    src = str(log.path) if log.path is not None else "trial log"
    if n_initial is not None:
        require_int("n_initial", n_initial, 1)
    for name, v in (("lambda_b", lambda_b), ("target_noise_mm", target_noise_mm)):
        if v is not None and not (
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0
        ):
            raise ValueError(f"{name}={v!r}: expected None or a finite number > 0")
    n0 = int(
        n_initial
        if n_initial is not None
        else _config_value(log, "n_initial_probes", DEFAULT_N_INITIAL, int)
    )
    lam = float(lambda_b if lambda_b is not None else _config_value(log, "lambda_b", 0.4))
    noise = float(
        target_noise_mm
        if target_noise_mm is not None
        else _config_value(log, "target_noise_mm", 0.3)
    )
    fit_options = _sigma_n_options(log, src)
    if n0 < 1:
        raise ValueError(f"{src}: n_initial={n0}: expected N_0 >= 1")
    g, p_, u = (np.asarray(log[c], dtype=np.float64) for c in ("g", "p", "u"))
    kind_raw = np.asarray(log["kind"])
    if kind_raw.dtype.kind == "f" and not np.all(np.isfinite(kind_raw)):
        raise ValueError(f"{src}: column 'kind': expected integer codes, got NaN/inf")
    kind = kind_raw.astype(np.int64)
    belief = np.asarray(log["belief"], dtype=np.float64)
    n = len(log)
    for name, a in (("g", g), ("p", p_), ("u", u)):
        if a.ndim != 2 or a.shape[0] != n or a.shape[1] < 1:
            raise ValueError(
                f"{src}: column {name!r}: expected shape ({n}, k) with k >= 1, got {a.shape}"
            )
    if n0 < 2 * u.shape[1]:
        raise ValueError(
            f"{src}: n_initial={n0}: expected N_0 >= 2·m = {2 * u.shape[1]} (the controller's "
            "rule: P_n is fitted from the N_0 probe responses)"
        )
    if belief.shape != (n, N_MODES) or kind.shape != (n,):
        raise ValueError(
            f"{src}: columns belief/kind: expected shapes ({n}, 3)/({n},), got "
            f"{belief.shape}/{kind.shape}"
        )
    if n < n0 + 2:
        raise ValueError(f"{src}: too few cycles ({n}); need at least N_0 + 2 = {n0 + 2}")
    # features at or beyond MAX_FEATURE_MM are no measurement (the controller holds on
    # them): their responses are skipped like non-finite ones
    g, p_ = (np.where(np.abs(a) < MAX_FEATURE_MM, a, np.nan) for a in (g, p_))
    dg, dp, uu = g[1:] - g[:-1], p_[1:] - p_[:-1], u[:-1]
    valid: NDArray[np.bool_] = np.asarray(
        np.isfinite(dg).all(1) & np.isfinite(dp).all(1) & np.isfinite(uu).all(1)
    )
    if not (valid[:n0].all() and np.all(kind[:n0] == KINDS.index("probe"))):
        raise ValueError(
            f"{src}: the first N_0={n0} cycles are not all finite probe "
            "responses (the nominal proxy response P_n is fitted from them)"
        )
    dg, dp = np.where(valid[:, None], dg, 0.0), np.where(valid[:, None], dp, 0.0)
    uu = np.where(valid[:, None], uu, 0.0)
    proxy = fit_proxy_response(uu[:n0], dg[:n0], lam, **fit_options)
    fb = belief[1:].copy()
    t_idx = np.arange(n - 1)
    f_valid = (t_idx >= n0 - 1) & np.isfinite(fb).all(1)
    fb[~f_valid] = np.nan
    true_mode = None
    if "true_mode" in log.columns:
        raw = np.asarray(log["true_mode"])
        if raw.shape != (n,) or not np.all(np.isin(raw, np.arange(-1, N_MODES))):
            raise ValueError(
                f"{src}: column 'true_mode': expected {n} mode codes in -1..{N_MODES - 1} "
                "(unknown, decoupled, coupled, blocked)"
            )
        true_mode = raw.astype(np.int64)[1:]
    # offline coupling from the filter's Coupled probability (module docstring);
    # the N_0 buffered cycles take the belief right after their replay
    w = np.nan_to_num(belief[np.maximum(t_idx + 1, n0), 1], nan=0.0)
    mu_J, var_J = estimate_coupling(
        dg[valid], dp[valid], w[valid], noise_var=noise**2, var_floor=coupling_var_floor
    )
    return TrialResponses(
        u=uu,
        dg=dg,
        dp=dp,
        valid=valid,
        kind=kind[:-1],
        filter_belief=fb,
        filter_valid=f_valid,
        true_mode=true_mode,
        proxy=proxy,
        mu_J=mu_J,
        var_J=var_J,
        n_initial=n0,
        target_noise_mm=noise,
        source=src,
    )


def estimate_coupling(
    dg: Array,
    dp: Array,
    weights: Array,
    *,
    noise_var: float,
    prior_var: float = COUPLING_PRIOR_VAR,
    var_floor: float = COUPLING_VAR_FLOOR,
) -> tuple[Array, Array]:
    """The offline constant coupling (μ_J, var_J), shapes (n_p, n_g) (module docstring).

    Weighted Bayesian linear regression Δp_t = J Δg_t + e_t, e_t ~ N(0, σ² I),
    each cycle's likelihood raised to the power w_t ∈ [0, 1], prior
    J_ij ~ N(0, s²) independent; the rows of J share the posterior covariance C:

    .. math::

        C^{-1} = \\sigma^{-2} \\textstyle\\sum_t w_t \\Delta g_t \\Delta g_t^\\top + s^{-2} I,\\quad
        \\mu_J = \\sigma^{-2} \\big(\\textstyle\\sum_t w_t \\Delta p_t \\Delta g_t^\\top\\big) C.

    Eq. (L=1) takes element-wise variances (independent GPs), whose predictive
    variance Σ_j var_ij Δg_j² ignores C's correlations; with Δg confined to
    range(A_n) (m < n_g) the diagonal of C would overstate it badly. So var_J is
    one value v for all elements, moment-matched on the weighted cycles,
    v = Σ_t w_t Δg_tᵀ C Δg_t / Σ_t w_t |Δg_t|², floored at ``var_floor``; with
    no weight at all, v = s² (the GP prior).
    """
    dg = np.asarray(dg, dtype=np.float64)
    dp = np.asarray(dp, dtype=np.float64)
    w = np.clip(np.asarray(weights, dtype=np.float64), 0.0, 1.0)
    n_g, n_p = dg.shape[1], dp.shape[1]
    prec = (dg * w[:, None]).T @ dg / noise_var + np.eye(n_g) / prior_var
    cov = np.linalg.inv(prec)
    cov = 0.5 * (cov + cov.T)
    mu = ((dp * w[:, None]).T @ dg / noise_var) @ cov
    denom = float(np.sum(w * np.sum(dg * dg, axis=1)))
    if denom > 0:
        v = float(np.sum(w * np.einsum("ti,ij,tj->t", dg, cov, dg))) / denom
    else:
        v = prior_var
    return mu, np.full((n_p, n_g), max(v, var_floor))


# --------------------------------------------------------------------------- emissions


@dataclass(frozen=True, eq=False)
class _TensorScmParameters:
    """Duck-typed :class:`cadet_ppl.scm.ScmParameters` whose λ_b and R_noise may carry
    gradients (ScmParameters stores λ_b as a float), for the scm factor functions."""

    A_n: Tensor
    scale_tril_n: Tensor
    R_noise: Tensor
    lambda_b: Tensor

    def mode_scales(self) -> Tensor:
        one = torch.ones((), dtype=DTYPE)
        return torch.stack([one, one, self.lambda_b.to(DTYPE).reshape(())])


def _params(
    resp: TrialResponses, lambda_b: float | Tensor, noise_scale: float | Tensor
) -> scm.ScmParameters:
    """Duck-typed SCM parameters for the scm factor functions (typed as ScmParameters)."""
    lam = torch.as_tensor(lambda_b, dtype=DTYPE)
    s = torch.as_tensor(noise_scale, dtype=DTYPE)
    A = torch.as_tensor(resp.proxy.A_n, dtype=DTYPE)
    L = torch.linalg.cholesky(torch.as_tensor(resp.proxy.Sigma_n, dtype=DTYPE))
    R = (s * s) * torch.eye(resp.n_p, dtype=DTYPE)
    return cast(scm.ScmParameters, _TensorScmParameters(A, L, R, lam))


def emission_log_likelihoods(
    resp: TrialResponses, lambda_b: float | Tensor, noise_scale: float | Tensor
) -> Tensor:
    """log L(𝒴_t | τ_t = k, u_t) for every cycle, shape (T, 3) (eqs. L=0, L=1, L=2).

    Uses the SCM's two factors (:func:`cadet_ppl.scm.proxy_response_dist`,
    :func:`cadet_ppl.scm.target_response_dist`) batched over (mode, cycle), with
    R_noise = ``noise_scale``² I (mm²) and the trial's offline (μ_J, var_J).
    Cycles that are not ``valid`` get 0 (likelihood 1). Differentiable in
    ``lambda_b`` and ``noise_scale`` when they are tensors.
    """
    prm = _params(resp, lambda_b, noise_scale)
    tau = torch.arange(N_MODES).reshape(N_MODES, 1)
    u = torch.as_tensor(resp.u, dtype=DTYPE)
    dg = torch.as_tensor(resp.dg, dtype=DTYPE)
    dp = torch.as_tensor(resp.dp, dtype=DTYPE)
    mu_J = torch.as_tensor(resp.mu_J, dtype=DTYPE)
    var_J = torch.as_tensor(resp.var_J, dtype=DTYPE)
    lg = scm.proxy_response_dist(prm, u, tau).log_prob(dg)  # (3, T)
    lp = scm.target_response_dist(prm, dg, tau, mu_J, var_J).log_prob(dp)  # (3, T)
    ll = (lg + lp).T
    return torch.where(torch.as_tensor(resp.valid).unsqueeze(-1), ll, torch.zeros_like(ll))


class EmissionModel:
    """Closed-form, vectorised :func:`emission_log_likelihoods` for repeated evaluation.

    Everything that does not depend on (λ_b, σ_R) is precomputed once per trial
    (whitened proxy residuals L_n⁻¹Δg and L_n⁻¹A_n u, log det Σ_n, the Coupled
    residual Δp − μ_J Δg and Σ^GP_p(Δg)), so one call is a handful of tensor ops
    — what SVI and NUTS evaluate thousands of times. Agrees with the SCM-based
    :func:`emission_log_likelihoods` to 1e-10 (tests). R_noise = σ_R² I.
    """

    def __init__(self, resp: TrialResponses) -> None:
        L = torch.linalg.cholesky(torch.as_tensor(resp.proxy.Sigma_n, dtype=DTYPE))
        dg = torch.as_tensor(resp.dg, dtype=DTYPE)
        dp = torch.as_tensor(resp.dp, dtype=DTYPE)
        mean = torch.as_tensor(resp.u, dtype=DTYPE) @ torch.as_tensor(resp.proxy.A_n, dtype=DTYPE).T
        solve = torch.linalg.solve_triangular
        self._a = solve(L, dg.T, upper=False).T  # (T, n_g)
        self._b = solve(L, mean.T, upper=False).T  # (T, n_g)
        self._const_g = 2.0 * torch.log(torch.diagonal(L)).sum() + resp.n_g * math.log(2 * math.pi)
        self._dp2 = (dp * dp).sum(-1)  # (T,)
        self._r1sq = (dp - dg @ torch.as_tensor(resp.mu_J, dtype=DTYPE).T) ** 2
        self._gp = (dg * dg) @ torch.as_tensor(resp.var_J, dtype=DTYPE).T
        self._n_p = resp.n_p
        self._valid = torch.as_tensor(resp.valid).unsqueeze(-1)

    def __call__(self, lambda_b: float | Tensor, noise_scale: float | Tensor) -> Tensor:
        """(T, 3) log L(𝒴_t | τ=k, u_t) (eqs. L=0, L=1, L=2); 0 on invalid cycles."""
        lam = torch.as_tensor(lambda_b, dtype=DTYPE)
        s2 = torch.as_tensor(noise_scale, dtype=DTYPE) ** 2
        lg0 = -0.5 * (((self._a - self._b) ** 2).sum(-1) + self._const_g)
        lg2 = -0.5 * (((self._a - lam * self._b) ** 2).sum(-1) + self._const_g)
        log2pi = math.log(2 * math.pi)
        lp_null = -0.5 * (self._dp2 / s2 + self._n_p * (torch.log(s2) + log2pi))
        v = s2 + self._gp
        lp1 = -0.5 * (self._r1sq / v + torch.log(v) + log2pi).sum(-1)
        ll = torch.stack([lg0 + lp_null, lg0 + lp1, lg2 + lp_null], dim=-1)
        return torch.where(self._valid, ll, torch.zeros_like(ll))


# --------------------------------------------------------------------------- forward-backward


def transition_matrix(switch_prob: float | Tensor) -> Tensor:
    """T (3, 3): T[j, k] = P(τ_{t+1}=k | τ_t=j) = 1 − ε if j = k else ε/2.

    Raises ValueError unless ε (``switch_prob``) is a number in [0, 1] (every such
    T is a stochastic matrix; a sampler may reach the ends in floating point).
    """
    e = torch.as_tensor(switch_prob, dtype=DTYPE)
    ev = e.detach()
    if ev.ndim != 0 or not bool(torch.isfinite(ev)) or not 0.0 <= float(ev) <= 1.0:
        raise ValueError(f"switch_prob={switch_prob!r}: expected a number in [0, 1]")
    eye = torch.eye(N_MODES, dtype=DTYPE)
    return eye * (1.0 - e) + (1.0 - eye) * (e / 2.0)


@dataclass(frozen=True)
class HmmPosterior:
    """Exact HMM marginals.

    Attributes:
        filtered: (T, 3) P(τ_t | 𝒴_0..𝒴_t) (the HMM's own forward filter).
        smoothed: (T, 3) P(τ_t | 𝒴_0..𝒴_{T−1}).
        log_marginal: log p(𝒴_0..𝒴_{T−1}) (nats).
    """

    filtered: Array
    smoothed: Array
    log_marginal: float


def _log_init(log_init: Tensor | Array | None) -> Tensor:
    """log P(τ_0): uniform if None, else (3,) log-probabilities (ValueError otherwise)."""
    if log_init is None:
        return torch.full((N_MODES,), -math.log(N_MODES), dtype=DTYPE)
    li = torch.as_tensor(log_init, dtype=DTYPE)
    v = li.detach()
    if (
        v.shape != (N_MODES,)
        or bool(torch.isnan(v).any())
        or bool((v == math.inf).any())
        or abs(float(torch.logsumexp(v, dim=0))) > 1e-6
    ):
        raise ValueError(
            "log_init: expected (3,) log-probabilities (logsumexp 0; -inf allowed), "
            f"got {log_init!r}"
        )
    return li


def _check_emission(log_emission: Tensor) -> None:
    v = log_emission.detach()
    nan = bool(torch.isnan(v).any())
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] != N_MODES or nan:
        raise ValueError(
            f"log_emission: expected (T >= 1, 3) log-likelihoods without NaN, got shape "
            f"{tuple(v.shape)}" + (" with NaN" if nan else "")
        )


def _log_matmul_exp(a: Tensor, b: Tensor) -> Tensor:
    """log(exp(a) @ exp(b)) over the last two dims, batched."""
    return torch.logsumexp(a.unsqueeze(-1) + b.unsqueeze(-3), dim=-2)


def log_marginal(
    log_emission: Tensor, switch_prob: float | Tensor, log_init: Tensor | None = None
) -> Tensor:
    """log p(𝒴_{0:T−1}) by the forward recursion (differentiable; τ summed out).

    .. math:: \\alpha_0 = \\pi \\odot L_0,\\quad
              \\alpha_t = (T^\\top \\alpha_{t-1}) \\odot L_t,\\quad
              \\log p = \\log \\textstyle\\sum_k \\alpha_{T-1}(k)

    Evaluated as a product of the per-cycle matrices M_t[j, k] = T[j, k] L_t(k)
    in log space, multiplied pairwise (a parallel scan: log₂ T batched steps,
    so the gradient graph stays small for NUTS).
    """
    log_emission = torch.as_tensor(log_emission, dtype=DTYPE)
    _check_emission(log_emission)
    log_T = torch.log(transition_matrix(switch_prob))
    a0 = _log_init(log_init) + log_emission[0]
    mats = log_T + log_emission[1:].unsqueeze(-2)  # (T-1, 3, 3)
    while mats.shape[0] > 1:
        n = mats.shape[0]
        paired = _log_matmul_exp(mats[0 : n - n % 2 : 2], mats[1 : n - n % 2 : 2])
        mats = torch.cat([paired, mats[n - n % 2 :]], dim=0) if n % 2 else paired
    if mats.shape[0] == 1:
        a0 = torch.logsumexp(a0.unsqueeze(-1) + mats[0], dim=-2)
    return torch.logsumexp(a0, dim=-1)


def forward_backward(
    log_emission: Tensor | Array, switch_prob: float, log_init: Tensor | Array | None = None
) -> HmmPosterior:
    """Exact filtered and smoothed marginals of the sticky HMM (log-space forward–backward).

    Args:
        log_emission: (T, 3) log L(𝒴_t | τ_t=k) (no NaN).
        switch_prob: ε in [0, 1].
        log_init: (3,) log P(τ_0) (normalised); uniform if None.

    Raises ValueError naming the argument otherwise.
    """
    le = torch.as_tensor(log_emission, dtype=DTYPE).detach()
    _check_emission(le)
    n = le.shape[0]
    with torch.no_grad():
        log_T = torch.log(transition_matrix(switch_prob))
        alpha = torch.empty_like(le)
        alpha[0] = _log_init(log_init) + le[0]
        for t in range(1, n):
            alpha[t] = torch.logsumexp(alpha[t - 1].unsqueeze(-1) + log_T, dim=-2) + le[t]
        beta = torch.zeros_like(le)
        for t in range(n - 2, -1, -1):
            beta[t] = torch.logsumexp(log_T + (le[t + 1] + beta[t + 1]).unsqueeze(0), dim=-1)
        logz = torch.logsumexp(alpha[-1], dim=-1)
        filt = alpha - torch.logsumexp(alpha, dim=-1, keepdim=True)
        smooth = alpha + beta - logz
        smooth = smooth - torch.logsumexp(smooth, dim=-1, keepdim=True)
    return HmmPosterior(
        filtered=filt.exp().numpy(), smoothed=smooth.exp().numpy(), log_marginal=float(logz)
    )


# --------------------------------------------------------------------------- the Pyro model


def hmm_model(
    resp: TrialResponses,
    lambda_b: float | Tensor,
    noise_scale: float | Tensor,
    switch_prob: float | Tensor,
    *,
    prefix: str = "",
) -> None:
    """The trial HMM as a Pyro model (module docstring): ``pyro.markov`` over the cycles.

    Sites per cycle t: ``f"{prefix}tau_{t}"`` (enumerated in parallel) and the SCM's
    observed ``f"dg{prefix}_{t}"`` / ``f"dp{prefix}_{t}"`` (via
    :func:`cadet_ppl.scm.observe_step`); invalid cycles are masked out. Needs no
    plates: use ``TraceEnum_ELBO(max_plate_nesting=0)`` or ``infer_discrete(...,
    first_available_dim=-1)``.
    """
    prm = _params(resp, lambda_b, noise_scale)
    trans = transition_matrix(switch_prob)
    init = torch.full((N_MODES,), 1.0 / N_MODES, dtype=DTYPE)
    mu_J = torch.as_tensor(resp.mu_J, dtype=DTYPE)
    var_J = torch.as_tensor(resp.var_J, dtype=DTYPE)
    u = torch.as_tensor(resp.u, dtype=DTYPE)
    dg = torch.as_tensor(resp.dg, dtype=DTYPE)
    dp = torch.as_tensor(resp.dp, dtype=DTYPE)
    tau: Tensor | None = None
    for t in pyro.markov(range(len(resp))):
        probs = init if tau is None else Vindex(trans)[tau]
        tau = pyro.sample(
            f"{prefix}tau_{t}", dist.Categorical(probs), infer={"enumerate": "parallel"}
        )
        with poutine.mask(mask=bool(resp.valid[t])):
            scm.observe_step(
                prm, u[t], tau, mu_J=mu_J, var_J=var_J, dg=dg[t], dp=dp[t], suffix=f"{prefix}_{t}"
            )


def _empty_guide(*args: Any, **kwargs: Any) -> None:
    pass


def pyro_smoothed_marginals(
    resp: TrialResponses, lambda_b: float, noise_scale: float, switch_prob: float
) -> Array:
    """P(τ_t | all 𝒴) from Pyro: ``TraceEnum_ELBO.compute_marginals`` on :func:`hmm_model`.

    Slow (one Pyro site per cycle); the reference for :func:`forward_backward`.
    Returns (T, 3).
    """
    elbo = pyro.infer.TraceEnum_ELBO(max_plate_nesting=0)
    marg = elbo.compute_marginals(hmm_model, _empty_guide, resp, lambda_b, noise_scale, switch_prob)
    out = np.empty((len(resp), N_MODES))
    for t in range(len(resp)):
        d = marg[f"tau_{t}"]
        out[t] = d.log_prob(torch.arange(N_MODES).reshape(N_MODES)).exp().detach().numpy()
    return out


def sample_mode_paths(
    resp: TrialResponses,
    lambda_b: float,
    noise_scale: float,
    switch_prob: float,
    *,
    num_samples: int,
    seed: int,
) -> NDArray[np.int64]:
    """Joint posterior draws of τ_{0:T−1} with ``infer_discrete(temperature=1)``.

    Forward-filter backward-sample through Pyro's enumeration; returns
    (num_samples, T) integer paths. Deterministic given ``seed`` (the global torch
    RNG is forked, not touched).
    """
    fn = pyro.infer.infer_discrete(hmm_model, first_available_dim=-1, temperature=1)
    paths = np.empty((int(num_samples), len(resp)), dtype=np.int64)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        for i in range(int(num_samples)):
            tr = poutine.trace(fn).get_trace(resp, lambda_b, noise_scale, switch_prob)
            paths[i] = [int(tr.nodes[f"tau_{t}"]["value"]) for t in range(len(resp))]
    return paths


def with_coupling(resp: TrialResponses, mu_J: Array, var_J: Array) -> TrialResponses:
    """The same responses with another offline coupling (μ_J, var_J) (n_p, n_g)."""
    mu_J, var_J = np.asarray(mu_J, dtype=np.float64), np.asarray(var_J, dtype=np.float64)
    shape = (resp.n_p, resp.n_g)
    if mu_J.shape != shape or var_J.shape != shape or np.any(var_J < 0):
        raise ValueError(f"mu_J/var_J: expected shape {shape} (var_J >= 0)")
    return replace(resp, mu_J=mu_J, var_J=var_J)
