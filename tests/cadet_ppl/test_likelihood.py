"""CompiledLikelihood against scipy and against samples of the SCM."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal as mvn

from cadet_ppl import scm
from cadet_ppl.likelihood import CompiledLikelihood, gp_predictive_cov
from cadet_ppl.proxy_response import ProxyResponse


def make_case(seed: int, n_g: int = 7, n_p: int = 5, m: int = 3, diagonal_R: bool = True):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n_g, m))
    X = rng.normal(size=(n_g, n_g))
    S = X @ X.T / n_g + 0.1 * np.eye(n_g)
    if diagonal_R:
        R = np.diag(rng.uniform(0.05, 0.2, size=n_p))
    else:
        Y = rng.normal(size=(n_p, n_p))
        R = 0.1 * (Y @ Y.T / n_p + np.eye(n_p))
    mu_J = rng.normal(size=(n_p, n_g))
    var_J = rng.uniform(0.0, 0.1, size=(n_p, n_g))
    return rng, ProxyResponse(A, S, 0.4), R, mu_J, var_J


def scipy_ll(proxy, R, mu_J, var_J, u, dg, dp):
    mean_g = proxy.A_n @ u
    lg0 = mvn.logpdf(dg, mean_g, proxy.Sigma_n)
    lg2 = mvn.logpdf(dg, proxy.lambda_b * mean_g, proxy.Sigma_n)
    lp0 = mvn.logpdf(dp, np.zeros(len(dp)), R)
    lp1 = mvn.logpdf(dp, mu_J @ dg, R + np.diag(var_J @ dg**2))
    return np.array([lg0 + lp0, lg0 + lp1, lg2 + lp0])


@pytest.mark.parametrize("diagonal_R", [True, False])
def test_log_likelihoods_match_scipy(diagonal_R):
    rng, proxy, R, mu_J, var_J = make_case(0, diagonal_R=diagonal_R)
    lik = CompiledLikelihood(proxy, R)
    assert lik.R_is_diagonal == diagonal_R
    for _ in range(10):
        u = 3 * rng.normal(size=3)
        dg = proxy.A_n @ u * rng.uniform(0.3, 1.2) + rng.normal(size=7)
        dp = rng.normal(size=5)
        np.testing.assert_allclose(
            lik.log_likelihoods(u, dg, dp, mu_J, var_J),
            scipy_ll(proxy, R, mu_J, var_J, u, dg, dp),
            rtol=1e-12,
            atol=1e-10,
        )


@pytest.mark.parametrize("per_step", [False, True])
def test_batch_equals_single_calls(per_step):
    rng, proxy, R, mu_J, var_J = make_case(1, diagonal_R=False)
    lik = CompiledLikelihood(proxy, R)
    N = 6
    u, dg, dp = rng.normal(size=(N, 3)), rng.normal(size=(N, 7)), rng.normal(size=(N, 5))
    mus = np.stack([mu_J * (1 + 0.1 * k) for k in range(N)]) if per_step else mu_J
    vs = np.stack([var_J * (1 + k) for k in range(N)]) if per_step else var_J
    batch = lik.log_likelihoods_batch(u, dg, dp, mus, vs)
    single = np.array(
        [
            lik.log_likelihoods(
                u[k], dg[k], dp[k], mus[k] if per_step else mu_J, vs[k] if per_step else var_J
            )
            for k in range(N)
        ]
    )
    np.testing.assert_allclose(batch, single, rtol=1e-12, atol=1e-10)


def test_gp_predictive_cov_is_the_independent_gp_variance():
    rng = np.random.default_rng(2)
    var_J, dg = rng.uniform(size=(3, 4)), rng.normal(size=4)
    # Monte Carlo over J_ij ~ N(0, σ²_ij) independent
    J = rng.normal(size=(200_000, 3, 4)) * np.sqrt(var_J)
    emp = np.cov((J @ dg).T)
    np.testing.assert_allclose(np.diag(emp), gp_predictive_cov(var_J, dg), rtol=0.02)
    assert np.all(np.abs(emp - np.diag(np.diag(emp))) < 0.02)


def test_predictive_moments_match_scm_samples():
    _, proxy, R, mu_J, var_J = make_case(3, diagonal_R=False)
    lik = CompiledLikelihood(proxy, R)
    params = scm.ScmParameters.from_proxy(proxy, R)
    u = np.array([2.0, -1.0, 0.5])
    means, covs = lik.predictive_moments(u, mu_J, var_J)
    assert means.shape == (3, 12) and covs.shape == (3, 12, 12)
    for k in range(3):
        obs = scm.sample_observations(params, np.tile(u, (20_000, 1)), mu_J, var_J, seed=k, mode=k)
        Y = np.concatenate([obs.dg, obs.dp], axis=1)
        scale = np.sqrt(np.diag(covs[k]))
        assert np.all(np.abs(Y.mean(0) - means[k]) < 5 * scale / np.sqrt(len(Y)))
        np.testing.assert_allclose(
            np.cov(Y.T) / np.outer(scale, scale), covs[k] / np.outer(scale, scale), atol=0.05
        )


def test_bad_noise_covariance():
    _, proxy, R, *_ = make_case(4)
    with pytest.raises(ValueError, match="R: expected a finite square"):
        CompiledLikelihood(proxy, np.ones(3))
    with pytest.raises(ValueError, match="R: expected a finite square"):
        CompiledLikelihood(proxy, np.full((5, 5), np.nan))
    with pytest.raises(ValueError, match="R: expected a positive-definite"):
        CompiledLikelihood(proxy, -R)
