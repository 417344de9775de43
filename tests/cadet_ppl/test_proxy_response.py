"""fit_proxy_response: least squares, shrinkage, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from cadet_ppl.proxy_response import ProxyResponse, fit_proxy_response


def probes(rng, n: int, m: int, magnitude: float = 5.0):
    d = rng.normal(size=(n, m))
    return magnitude * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_least_squares_recovers_A_exactly_without_noise():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(8, 3))
    u = probes(rng, 10, 3)
    fit = fit_proxy_response(u, u @ A.T, 0.4)
    np.testing.assert_allclose(fit.A_n, A, atol=1e-10)
    assert fit.n_pairs == 10 and fit.lambda_b == 0.4
    np.testing.assert_allclose(fit.nominal_mean(u[0]), A @ u[0], atol=1e-9)


def test_least_squares_recovers_A_and_noise_with_many_pairs():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 2))
    u = probes(rng, 4000, 2)
    noise = 0.3 * rng.normal(size=(4000, 4))
    fit = fit_proxy_response(u, u @ A.T + noise, 0.4, shrinkage=0.0, variance_floor=0.0)
    np.testing.assert_allclose(fit.A_n, A, atol=0.02)
    np.testing.assert_allclose(fit.Sigma_n, 0.09 * np.eye(4), atol=0.01)


def test_unbiased_sigma_n_removes_the_small_sample_bias():
    """With N_0 = 10 opposite-pair probes (as the controller's) and m = 2 the
    empirical Σ_n averages (N − m − 1)/N = 0.7 of the true covariance; the
    unbiased option averages 1."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 2))
    diag = {False: [], True: []}
    for _ in range(3000):
        d = probes(rng, 5, 2)
        u = np.concatenate([d, -d])
        dg = u @ A.T + 0.3 * rng.normal(size=(10, 3))
        for unbiased in diag:
            fit = fit_proxy_response(
                u, dg, 0.4, shrinkage=0.0, variance_floor=0.0, unbiased=unbiased
            )
            diag[unbiased].append(np.diag(fit.Sigma_n).mean() / 0.09)
    assert np.mean(diag[False]) == pytest.approx(0.7, abs=0.02)
    assert np.mean(diag[True]) == pytest.approx(1.0, abs=0.03)
    with pytest.raises(ValueError, match="too few pairs"):
        fit_proxy_response(probes(rng, 3, 2), np.zeros((3, 3)), 0.4, unbiased=True)


def test_shrinkage_makes_sigma_positive_definite_when_ng_exceeds_n0():
    rng = np.random.default_rng(2)
    n_g, N0 = 24, 10
    A = rng.normal(size=(n_g, 2))
    u = probes(rng, N0, 2)
    dg = u @ A.T + 0.2 * rng.normal(size=(N0, n_g))
    resid = dg - u @ np.linalg.lstsq(u, dg, rcond=None)[0]
    assert np.linalg.matrix_rank(np.cov(resid.T)) < n_g  # the empirical one is singular
    fit = fit_proxy_response(u, dg, 0.4)
    w = np.linalg.eigvalsh(fit.Sigma_n)
    assert w.min() >= 0.01 - 1e-12 and 0.0 <= fit.shrinkage <= 1.0
    np.testing.assert_allclose(fit.Sigma_n, fit.Sigma_n.T)
    with pytest.raises(ValueError, match="Sigma_n.*positive-definite"):
        fit_proxy_response(u, dg, 0.4, shrinkage=0.0, variance_floor=0.0)


def test_stiff_response_and_lambda_sweep():
    rng = np.random.default_rng(3)
    fit = fit_proxy_response(probes(rng, 10, 2), rng.normal(size=(10, 5)), 0.4)
    np.testing.assert_array_equal(fit.mode_scales(), [1.0, 1.0, 0.4])
    other = fit.with_lambda_b(0.7)
    assert other.lambda_b == 0.7 and np.array_equal(other.A_n, fit.A_n)


def test_bad_inputs():
    rng = np.random.default_rng(4)
    u, dg = probes(rng, 10, 2), rng.normal(size=(10, 5))
    with pytest.raises(ValueError, match="too few pairs"):
        fit_proxy_response(u[:2], dg[:2])
    with pytest.raises(ValueError, match="rank-deficient"):
        fit_proxy_response(np.tile(u[:1], (10, 1)), dg)
    bad = dg.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        fit_proxy_response(u, bad)
    with pytest.raises(ValueError, match="u: expected shape"):
        fit_proxy_response(u[:, 0], dg)
    with pytest.raises(ValueError, match="dg: expected shape"):
        fit_proxy_response(u, dg[:9])
    for lam in (0.0, 1.0, -0.2, 1.7):
        with pytest.raises(ValueError, match="lambda_b.*\\(0, 1\\)"):
            fit_proxy_response(u, dg, lam)
    with pytest.raises(ValueError, match="shrinkage"):
        fit_proxy_response(u, dg, shrinkage=1.5)
    with pytest.raises(ValueError, match="variance_floor"):
        fit_proxy_response(u, dg, variance_floor=-1.0)
    with pytest.raises(ValueError, match="Sigma_n.*positive-definite"):
        ProxyResponse(np.ones((2, 2)), -np.eye(2), 0.4)
    with pytest.raises(ValueError, match="Sigma_n: expected shape"):
        ProxyResponse(np.ones((2, 2)), np.eye(3), 0.4)
    with pytest.raises(ValueError, match="A_n: expected a 2-D"):
        ProxyResponse(np.ones(2), np.eye(2), 0.4)


def test_target_noise_estimate_recovers_residual_variance_and_floor():
    from cadet_ppl.proxy_response import estimate_target_noise

    rng = np.random.default_rng(2)
    u = probes(rng, 3000, 2)
    B = rng.normal(size=(6, 2))
    dp = u @ B.T + 0.4 * rng.normal(size=(3000, 6))
    R = estimate_target_noise(u, dp, floor_mm=0.05)
    np.testing.assert_allclose(R, np.eye(6) * R[0, 0])
    assert abs(np.sqrt(R[0, 0]) - 0.4) < 0.01
    # opposite pairs (d, -d): the linear part cancels, and a pair in another
    # mode (here: a target that did not move) does not inflate the estimate
    v = probes(rng, 1000, 2)
    up = np.repeat(v, 2, axis=0) * np.tile([[1.0], [-1.0]], (1000, 1))
    noise = 0.4 * rng.normal(size=(2001, 6))
    dpp = up @ B.T + np.diff(noise, axis=0) / np.sqrt(2.0)
    dpp[:400] = np.diff(noise[:401], axis=0) / np.sqrt(2.0)  # frozen target
    assert abs(np.sqrt(estimate_target_noise(up, dpp, 0.05)[0, 0]) - 0.4) < 0.02
    # a noise-free linear response hits the floor, never a singular R
    R0 = estimate_target_noise(u[:10], u[:10] @ B.T, floor_mm=0.05)
    np.testing.assert_allclose(R0, np.eye(6) * 0.05**2)


@pytest.mark.parametrize(
    "us,dps,floor,match",
    [
        (np.zeros((2, 2)), np.zeros((2, 4)), 0.05, "more responses"),
        (np.zeros((5, 2)), np.zeros((4, 4)), 0.05, "same N"),
        (np.full((5, 2), np.nan), np.zeros((5, 4)), 0.05, "finite"),
        (np.ones((5, 2)), np.zeros((5, 4)), 0.0, "floor_mm"),
    ],
)
def test_target_noise_estimate_bad_input(us, dps, floor, match):
    from cadet_ppl.proxy_response import estimate_target_noise

    with pytest.raises(ValueError, match=match):
        estimate_target_noise(us, dps, floor)
