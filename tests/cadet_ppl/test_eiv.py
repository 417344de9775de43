"""The optional errors-in-variables term σ_e² μ_J μ_Jᵀ of eq. L=1 (``eiv_noise_mm``).

Every place that evaluates the Coupled target covariance Σ_p,1 must agree: the
compiled likelihood (single and batched), the Pyro model, the predictive
moments and both probe scores.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal as mvn

from cadet_ppl import probing as P
from cadet_ppl import scm
from cadet_ppl.config import CadetConfig
from cadet_ppl.likelihood import CompiledLikelihood
from cadet_ppl.probing import moment_matched_entropy
from cadet_ppl.proxy_response import ProxyResponse

EIV = 0.09  # σ_e = 0.3 mm


def make_case(seed: int, diagonal_R: bool, n_g: int = 5, n_p: int = 4, m: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n_g, m))
    X = rng.normal(size=(n_g, n_g))
    S = X @ X.T / n_g + 0.1 * np.eye(n_g)
    if diagonal_R:
        R = np.diag(rng.uniform(0.05, 0.2, size=n_p))
    else:
        Y = rng.normal(size=(n_p, n_p))
        R = 0.1 * (Y @ Y.T / n_p + np.eye(n_p))
    mu_J = rng.normal(scale=0.5, size=(n_p, n_g))
    var_J = rng.uniform(0.0, 0.05, size=(n_p, n_g))
    return rng, ProxyResponse(A, S, 0.4), R, mu_J, var_J


def reference(proxy, R, mu_J, var_J, u, dg, dp, eiv):
    mean_g = proxy.A_n @ u
    lg0 = mvn.logpdf(dg, mean_g, proxy.Sigma_n)
    lg2 = mvn.logpdf(dg, proxy.lambda_b * mean_g, proxy.Sigma_n)
    lp0 = mvn.logpdf(dp, np.zeros(len(dp)), R)
    lp1 = mvn.logpdf(dp, mu_J @ dg, R + np.diag(var_J @ dg**2) + eiv * mu_J @ mu_J.T)
    return np.array([lg0 + lp0, lg0 + lp1, lg2 + lp0])


@pytest.mark.parametrize("diagonal_R", [True, False])
def test_compiled_and_pyro_match_the_closed_form(diagonal_R: bool) -> None:
    rng, proxy, R, mu_J, var_J = make_case(0, diagonal_R)
    lik = CompiledLikelihood(proxy, R, eiv_var=EIV)
    params = scm.ScmParameters.from_proxy(proxy, R, eiv_var=EIV)
    for _ in range(5):
        u = 3 * rng.normal(size=2)
        dg = proxy.A_n @ u + rng.normal(size=5)
        dp = mu_J @ dg + rng.normal(size=4)
        ref = reference(proxy, R, mu_J, var_J, u, dg, dp, EIV)
        np.testing.assert_allclose(lik.log_likelihoods(u, dg, dp, mu_J, var_J), ref, atol=1e-10)
        np.testing.assert_allclose(
            scm.log_likelihoods(params, u, dg, dp, mu_J, var_J), ref, atol=1e-9
        )
    # the term changes only the Coupled factor, and only when μ_J ≠ 0
    plain = CompiledLikelihood(proxy, R)
    d = lik.log_likelihoods(u, dg, dp, mu_J, var_J) - plain.log_likelihoods(u, dg, dp, mu_J, var_J)
    assert abs(d[0]) < 1e-10 and abs(d[2]) < 1e-10 and abs(d[1]) > 1e-3
    zero = np.zeros_like(mu_J)
    np.testing.assert_allclose(
        lik.log_likelihoods(u, dg, dp, zero, var_J),
        plain.log_likelihoods(u, dg, dp, zero, var_J),
        atol=1e-10,
    )


@pytest.mark.parametrize("per_step", [False, True])
def test_batch_equals_single_calls(per_step: bool) -> None:
    rng, proxy, R, mu_J, var_J = make_case(1, diagonal_R=True)
    lik = CompiledLikelihood(proxy, R, eiv_var=EIV)
    N = 4
    u, dg, dp = rng.normal(size=(N, 2)), rng.normal(size=(N, 5)), rng.normal(size=(N, 4))
    mus = np.stack([mu_J * (1 + 0.2 * k) for k in range(N)]) if per_step else mu_J
    vs = np.stack([var_J] * N) if per_step else var_J
    single = np.array(
        [
            lik.log_likelihoods(u[k], dg[k], dp[k], mus[k] if per_step else mu_J, var_J)
            for k in range(N)
        ]
    )
    np.testing.assert_allclose(lik.log_likelihoods_batch(u, dg, dp, mus, vs), single, atol=1e-10)


def test_the_term_is_the_covariance_of_a_noisy_proxy_measurement() -> None:
    """Monte Carlo: Δp − J Δg_measured has covariance R + σ_e² J Jᵀ when Δg is measured
    with N(0, σ_e² I) noise and J is known (σ²_ij = 0)."""
    rng, proxy, R, J, _ = make_case(2, diagonal_R=False)
    lik = CompiledLikelihood(proxy, R, eiv_var=EIV)
    n = 200_000
    dg_true = rng.normal(scale=2.0, size=(n, 5))
    dp = dg_true @ J.T + rng.multivariate_normal(np.zeros(4), R, size=n)
    dg_meas = dg_true + rng.normal(scale=np.sqrt(EIV), size=(n, 5))
    emp = np.cov((dp - dg_meas @ J.T).T)
    np.testing.assert_allclose(emp, lik.coupled_noise(J), atol=0.01)


def test_predictive_moments_match_pyro_samples() -> None:
    _, proxy, R, mu_J, var_J = make_case(3, diagonal_R=True)
    lik = CompiledLikelihood(proxy, R, eiv_var=EIV)
    params = scm.ScmParameters.from_proxy(proxy, R, eiv_var=EIV)
    u = np.array([2.0, -1.0])
    means, covs = lik.predictive_moments(u, mu_J, var_J)
    obs = scm.sample_observations(params, np.tile(u, (20_000, 1)), mu_J, var_J, seed=1, mode=1)
    Y = np.concatenate([obs.dg, obs.dp], axis=1)
    scale = np.sqrt(np.diag(covs[1]))
    np.testing.assert_allclose(
        np.cov(Y.T) / np.outer(scale, scale), covs[1] / np.outer(scale, scale), atol=0.05
    )


@pytest.mark.parametrize("diagonal_R", [True, False])
def test_probe_scores_use_the_same_coupled_covariance(diagonal_R: bool) -> None:
    rng, proxy, R, mu_J, var_J = make_case(4, diagonal_R)
    lik = CompiledLikelihood(proxy, R, eiv_var=EIV)
    b = np.array([0.3, 0.3, 0.4])
    U = rng.normal(scale=3.0, size=(4, 2))
    # eig: moment matching of the exact predictive moments
    ref = []
    for u in U:
        means, covs = lik.predictive_moments(u, mu_J, var_J)
        mbar = b @ means
        Sbar = sum(b[k] * (covs[k] + np.outer(means[k] - mbar, means[k] - mbar)) for k in range(3))
        ref.append(0.5 * np.linalg.slogdet(2 * np.pi * np.e * Sbar)[1])
    np.testing.assert_allclose(moment_matched_entropy(lik, b, U, mu_J, var_J), ref, atol=1e-9)
    # mi: one draw per mode, posteriors from the exact likelihoods
    eg, ep = rng.normal(size=(1, 5)), rng.normal(size=(1, 4))
    got = P._expected_posterior_entropy(lik, P._noise_factors(lik), b, U, mu_J, var_J, eg, ep)
    L_n, L_R = np.linalg.cholesky(proxy.Sigma_n), np.linalg.cholesky(R)
    for c, u in enumerate(U):
        h = 0.0
        for k, lam in enumerate((1.0, 1.0, proxy.lambda_b)):
            dg = lam * proxy.A_n @ u + L_n @ eg[0]
            if k == 1:
                cov = lik.coupled_noise(mu_J) + np.diag((dg**2) @ var_J.T)
                dp = mu_J @ dg + np.linalg.cholesky(cov) @ ep[0]
            else:
                dp = L_R @ ep[0]
            z = lik.log_likelihoods(u, dg, dp, mu_J, var_J) + np.log(b)
            post = np.exp(z - z.max())
            post /= post.sum()
            h += b[k] * -np.sum(post * np.log(np.maximum(post, 1e-300)))
        assert got[c] == pytest.approx(h, abs=1e-9)


def test_bad_values_name_the_field() -> None:
    _, proxy, R, *_ = make_case(5, diagonal_R=True)
    with pytest.raises(ValueError, match="eiv_var"):
        CompiledLikelihood(proxy, R, eiv_var=-1.0)
    with pytest.raises(ValueError, match="eiv_var"):
        scm.ScmParameters.from_proxy(proxy, R, eiv_var=float("nan"))
    with pytest.raises(ValueError, match="CadetConfig.eiv_noise_mm"):
        CadetConfig(eiv_noise_mm=-0.1)
    assert CadetConfig().eiv_noise_mm == CadetConfig.paper().eiv_noise_mm == 0.0
