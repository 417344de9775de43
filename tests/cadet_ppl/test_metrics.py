"""Metrics: e_t, DTR, entropy, settlement, and Proposition 1 (KL(L0 ‖ L2) → 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cadet_ppl import metrics, scm
from cadet_ppl.config import CadetConfig
from cadet_ppl.likelihood import CompiledLikelihood
from cadet_ppl.proxy_response import ProxyResponse


def test_shape_error_is_mean_point_distance():
    p = np.array([0.0, 0.0, 3.0, 4.0, 1.0, 1.0])
    pd = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 1.0])
    assert metrics.shape_error(p, pd) == pytest.approx((1.0 + 5.0 + 0.0) / 3)
    batch = metrics.shape_error(np.stack([p, pd]), pd)
    np.testing.assert_allclose(batch, [2.0, 0.0])
    assert metrics.shape_error(p, pd, dim=3) == pytest.approx(
        (np.linalg.norm([0, -1, 3]) + np.linalg.norm([4, 0, 0])) / 2
    )


def test_dtr_formula():
    dp = np.array([3.0, 4.0, 0.0, 0.0])  # mean |Δp_i| = 2.5
    dg = np.array([1.0, 0.0, 0.0, 2.0, 0.0, 0.0])  # mean |Δg_j| = 1
    assert metrics.dtr(dp, dg, eps_dtr=1e-6) == pytest.approx(2.5 / (1.0 + 1e-6), rel=1e-12)
    assert metrics.deformation_transmission_ratio(np.zeros(4), np.zeros(6)) == 0.0
    assert metrics.dtr(dp, np.zeros(6), eps_dtr=0.5) == pytest.approx(5.0)


def test_belief_entropy():
    assert metrics.belief_entropy([1 / 3, 1 / 3, 1 / 3]) == pytest.approx(math.log(3))
    assert metrics.belief_entropy([1.0, 0.0, 0.0]) == 0.0
    assert metrics.belief_entropy([0.5, 0.5, 0.0]) == pytest.approx(math.log(2))


def test_settlement_counter_needs_ns_consecutive_cycles():
    s = metrics.Settlement.from_config(CadetConfig())
    assert (s.eps_p, s.eps_u, s.n_cycles) == (5.0, 0.6, 20)
    small = np.array([0.3, 0.4])  # ‖u‖ = 0.5 ≤ 0.6
    for _ in range(19):
        assert not s.update(4.9, small)
    assert s.update(5.0, small) and s.count == 20  # boundary values count (≤)
    assert not s.update(5.01, small) and s.count == 0
    for _ in range(19):
        s.update(1.0, small)
    assert not s.update(1.0, [0.6, 0.1])  # ‖u‖ > ε_u resets
    assert not s.update(math.nan, small) and s.count == 0
    s.update(1.0, small)
    s.reset()
    assert s.count == 0
    assert metrics.settlement_condition(5.0, [0.6, 0.0])
    assert not metrics.settlement_condition(1.0, [0.0, np.inf])


def make_proxy(seed: int, n_g: int = 6, m: int = 2, lambda_b: float = 0.4):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_g, n_g))
    return rng, ProxyResponse(
        rng.normal(size=(n_g, m)), X @ X.T / n_g + 0.3 * np.eye(n_g), lambda_b
    )


@pytest.mark.parametrize("lambda_b", [0.2, 0.4, 0.9])
def test_proposition1_closed_form_equals_general_gaussian_kl(lambda_b):
    rng, proxy = make_proxy(0, lambda_b=lambda_b)
    n_p = 4
    lik = CompiledLikelihood(proxy, 0.09 * np.eye(n_p))
    mu_J, var_J = rng.normal(size=(n_p, 6)), rng.uniform(size=(n_p, 6))
    for _ in range(5):
        u = 5 * rng.normal(size=2)
        means, covs = lik.predictive_moments(u, mu_J, var_J)  # full Y = [Δg; Δp]
        general = metrics.gaussian_kl(means[0], covs[0], means[2], covs[2])
        closed = metrics.kl_decoupled_blocked(proxy, u)
        Ln = np.linalg.cholesky(proxy.Sigma_n)
        z = np.linalg.solve(Ln, proxy.A_n @ u)
        assert closed == pytest.approx(0.5 * (1 - lambda_b) ** 2 * z @ z, rel=1e-12)
        assert general == pytest.approx(closed, rel=1e-9, abs=1e-12)


def test_proposition1_kl_vanishes_as_u_goes_to_zero():
    rng, proxy = make_proxy(1)
    lik = CompiledLikelihood(proxy, 0.09 * np.eye(3))
    mu_J, var_J = np.zeros((3, 6)), np.full((3, 6), 0.01)
    u0 = np.array([4.0, -3.0])
    kls = []
    for k in range(8):
        u = u0 * 10.0**-k
        means, covs = lik.predictive_moments(u, mu_J, var_J)
        kls.append(metrics.gaussian_kl(means[0], covs[0], means[2], covs[2]))
        assert kls[-1] == pytest.approx(metrics.kl_decoupled_blocked(proxy, u), rel=1e-8, abs=1e-15)
    assert all(b < a for a, b in zip(kls, kls[1:]))
    assert kls[-1] < 1e-12 * kls[0] * 100  # quadratic in ‖u‖: 1e-14 of the start
    assert metrics.kl_decoupled_blocked(proxy, np.zeros(2)) == 0.0


def test_proposition1_monte_carlo_kl_from_scm_samples():
    """KL(L0 ‖ L2) = E_{Y ~ L0}[log L0(Y) − log L2(Y)], with Y sampled from the SCM."""
    rng, proxy = make_proxy(2)
    R = 0.09 * np.eye(3)
    lik = CompiledLikelihood(proxy, R)
    params = scm.ScmParameters.from_proxy(proxy, R)
    mu_J, var_J = rng.normal(size=(3, 6)), np.full((3, 6), 0.01)
    u = np.array([1.5, -1.0])
    N = 20_000
    obs = scm.sample_observations(params, np.tile(u, (N, 1)), mu_J, var_J, seed=0, mode=0)
    ll = lik.log_likelihoods_batch(obs.u, obs.dg, obs.dp, mu_J, var_J)
    d = ll[:, 0] - ll[:, 2]
    closed = metrics.kl_decoupled_blocked(proxy, u)
    assert abs(d.mean() - closed) < 4 * d.std() / math.sqrt(N)


def test_bad_inputs():
    with pytest.raises(ValueError, match="p: expected flattened 2-D points"):
        metrics.shape_error(np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="p_desired"):
        metrics.shape_error(np.ones(4), np.ones(6))
    with pytest.raises(ValueError, match="p: expected finite"):
        metrics.shape_error(np.array([0, np.nan]), np.zeros(2))
    with pytest.raises(ValueError, match="eps_dtr"):
        metrics.dtr(np.ones(2), np.ones(2), eps_dtr=0.0)
    with pytest.raises(ValueError, match="dg"):
        metrics.dtr(np.ones(2), np.ones(3))
    with pytest.raises(ValueError, match="probs"):
        metrics.belief_entropy([0.5, 0.6, 0.0])
    with pytest.raises(ValueError, match="probs"):
        metrics.belief_entropy([np.nan, 0.5, 0.5])
    with pytest.raises(ValueError, match="eps_p"):
        metrics.Settlement(eps_p=-1.0)
    with pytest.raises(ValueError, match="n_cycles"):
        metrics.Settlement(n_cycles=0)
    with pytest.raises(ValueError, match="cov0/cov1.*positive-definite"):
        metrics.gaussian_kl(np.zeros(2), -np.eye(2), np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="mean0/mean1"):
        metrics.gaussian_kl(np.zeros(2), np.eye(2), np.zeros(3), np.eye(2))
    _, proxy = make_proxy(3)
    with pytest.raises(ValueError, match="u: expected a finite action of shape \\(2,\\)"):
        metrics.kl_decoupled_blocked(proxy, np.ones(3))
    with pytest.raises(ValueError, match="u: expected a finite action"):
        metrics.kl_decoupled_blocked(proxy, np.array([np.nan, 0.0]))


def test_mean_displacement_is_the_dtr_numerator():
    dp = np.array([3.0, 4.0, 0.0, 1.0])  # features moved 5 and 1 mm
    assert metrics.mean_displacement(dp) == 3.0
    assert metrics.dtr(dp, np.array([1.0, 0.0]), eps_dtr=1e-9) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="d:"):
        metrics.mean_displacement(np.ones(3))
