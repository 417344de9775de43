"""Tests of cadet_ppl.probing: candidates, the eig score, the calibrated MI, the Prober."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cadet_ppl import probing as P
from cadet_ppl.likelihood import CompiledLikelihood
from cadet_ppl.probing import (
    ProbeChoice,
    Prober,
    belief_entropy,
    candidate_directions,
    moment_matched_entropy,
    mutual_information,
    mutual_information_bruteforce,
)
from cadet_ppl.proxy_response import ProxyResponse


def random_likelihood(
    n_g: int,
    n_p: int,
    m: int,
    rng: np.random.Generator,
    full_R: bool = False,
    lambda_b: float = 0.4,
) -> CompiledLikelihood:
    A = rng.normal(scale=0.6, size=(n_g, m))
    Q = rng.normal(size=(n_g, n_g))
    S = 0.2 * Q @ Q.T / n_g + 0.05 * np.eye(n_g)
    if full_R:
        Q = rng.normal(size=(n_p, n_p))
        R = 0.1 * Q @ Q.T / n_p + 0.05 * np.eye(n_p)
    else:
        R = np.diag(rng.uniform(0.05, 0.2, n_p))
    return CompiledLikelihood(ProxyResponse(A, S, lambda_b), R)


def gp_moments(n_g: int, n_p: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(scale=0.3, size=(n_p, n_g)), rng.uniform(0.0, 0.1, size=(n_p, n_g))


B = np.array([0.3, 0.3, 0.4])


# ----------------------------------------------------- the exact-answer case
@pytest.fixture(scope="module")
def exact_case():
    """n_g = n_p = 1, m = 2: I(τ; 𝒴) by Gauss–Hermite quadrature (converged to ~1e-8)."""
    lik = CompiledLikelihood(
        ProxyResponse(np.array([[0.3, 0.08]]), np.array([[0.5]]), 0.4), np.array([[0.2]])
    )
    mu, var = np.array([[0.5]]), np.array([[0.02]])
    t = np.linspace(0.0, np.pi, 7, endpoint=False)
    U = 5.0 * np.stack([np.cos(t), np.sin(t)], axis=1)
    exact = np.array([mutual_information_bruteforce(lik, B, u, mu, var, n_nodes=32) for u in U])
    return lik, mu, var, U, exact


def test_bruteforce_quadrature_is_converged(exact_case) -> None:
    lik, mu, var, U, exact = exact_case
    coarse = mutual_information_bruteforce(lik, B, U[1], mu, var, n_nodes=24)
    assert abs(coarse - exact[1]) < 1e-6
    assert np.all(exact > 0) and np.all(exact < belief_entropy(B))


def test_mi_matches_bruteforce_and_eig_picks_the_same_probe(exact_case) -> None:
    lik, mu, var, U, exact = exact_case
    mi = mutual_information(lik, B, U, mu, var, n_samples=40000, rng=np.random.default_rng(0))
    # MC standard error at 40000 draws per mode is ~1e-3 nats here
    np.testing.assert_allclose(mi, exact, atol=4e-3)
    eig = moment_matched_entropy(lik, B, U, mu, var)
    assert np.argmax(eig) == np.argmax(exact) == np.argmax(mi)
    # the paper's score is not an information quantity: it exceeds H(b)
    assert np.all(eig > belief_entropy(B))


def test_mi_default_draws_rank_like_the_truth(exact_case) -> None:
    lik, mu, var, U, exact = exact_case
    mi = mutual_information(lik, B, U, mu, var, n_samples=64, rng=np.random.default_rng(1))
    assert np.corrcoef(mi, exact)[0, 1] > 0.95
    assert np.abs(mi - exact).max() < 0.1


def test_bruteforce_sampling_agrees_with_quadrature(exact_case) -> None:
    lik, mu, var, U, exact = exact_case
    est = mutual_information_bruteforce(
        lik, B, U[0], mu, var, method="sample", n_samples=4000, rng=np.random.default_rng(2)
    )
    assert abs(est - exact[0]) < 0.05


# --------------------------------------------------------- algebra checks
@pytest.mark.parametrize("full_R", [False, True])
def test_eig_equals_moment_matching_of_predictive_moments(full_R: bool) -> None:
    rng = np.random.default_rng(3)
    lik = random_likelihood(3, 4, 3, rng, full_R=full_R)
    mu, var = gp_moments(3, 4, rng)
    U = rng.normal(size=(5, 3))
    ref = []
    for u in U:
        means, covs = lik.predictive_moments(u, mu, var)
        mbar = B @ means
        Sbar = sum(B[k] * (covs[k] + np.outer(means[k] - mbar, means[k] - mbar)) for k in range(3))
        ref.append(0.5 * np.linalg.slogdet(2 * np.pi * np.e * Sbar)[1])
    np.testing.assert_allclose(moment_matched_entropy(lik, B, U, mu, var), ref, atol=1e-9)


@pytest.mark.parametrize("full_R", [False, True])
def test_mi_per_draw_posteriors_use_the_exact_likelihoods(full_R: bool) -> None:
    """One draw per mode: the vectorised estimator equals posteriors from log_likelihoods."""
    rng = np.random.default_rng(4)
    n_g, n_p, m = 3, 4, 2
    lik = random_likelihood(n_g, n_p, m, rng, full_R=full_R)
    mu, var = gp_moments(n_g, n_p, rng)
    U = rng.normal(scale=3.0, size=(4, m))
    eg, ep = rng.normal(size=(1, n_g)), rng.normal(size=(1, n_p))
    got = P._expected_posterior_entropy(lik, P._noise_factors(lik), B, U, mu, var, eg, ep)
    L_n = np.linalg.cholesky(lik.proxy.Sigma_n)
    L_R = np.linalg.cholesky(lik.R)
    scales = (1.0, 1.0, lik.proxy.lambda_b)
    for c, u in enumerate(U):
        h = 0.0
        for k in range(3):
            dg = scales[k] * lik.proxy.A_n @ u + L_n @ eg[0]
            if k == 1:
                cov = lik.R + np.diag((dg**2) @ var.T)
                dp = mu @ dg + np.linalg.cholesky(cov) @ ep[0]
            else:
                dp = L_R @ ep[0]
            z = lik.log_likelihoods(u, dg, dp, mu, var) + np.log(B)
            post = np.exp(z - z.max())
            post /= post.sum()
            h += B[k] * -np.sum(post * np.log(post))
        assert got[c] == pytest.approx(h, abs=1e-9)


def test_mi_of_a_certain_belief_is_zero() -> None:
    rng = np.random.default_rng(5)
    lik = random_likelihood(2, 2, 2, rng)
    mu, var = gp_moments(2, 2, rng)
    U = rng.normal(size=(3, 2))
    for k in range(3):
        b = np.eye(3)[k]
        assert np.all(mutual_information(lik, b, U, mu, var, rng=rng) == 0.0)
        assert np.all(np.isfinite(moment_matched_entropy(lik, b, U, mu, var)))
    assert mutual_information_bruteforce(lik, np.eye(3)[1], U[0], mu, var, n_nodes=8) == 0.0


# ------------------------------------------------------------- properties
@settings(max_examples=30, deadline=None)
@given(
    n_g=st.integers(1, 4),
    n_p=st.integers(1, 4),
    m=st.integers(2, 4),
    seed=st.integers(0, 2**31 - 1),
    b=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).filter(lambda v: sum(v) > 1e-3),
    scale=st.sampled_from([1e-3, 1.0, 30.0]),
    full_R=st.booleans(),
)
def test_mi_is_between_zero_and_belief_entropy(n_g, n_p, m, seed, b, scale, full_R) -> None:
    rng = np.random.default_rng(seed)
    lik = random_likelihood(n_g, n_p, m, rng, full_R=full_R)
    b = np.asarray(b) / np.sum(b)
    mu, var = gp_moments(n_g, n_p, rng)
    U = scale * rng.normal(size=(6, m))
    mi = mutual_information(lik, b, U, mu, var, n_samples=16, rng=rng)
    assert np.all(np.isfinite(mi))
    assert np.all(mi >= 0.0) and np.all(mi <= belief_entropy(b) + 1e-12)
    assert np.all(np.isfinite(moment_matched_entropy(lik, b, U, mu, var)))


@settings(max_examples=40, deadline=None)
@given(
    m=st.integers(2, 5),
    n=st.integers(1, 16),
    seed=st.integers(0, 2**31 - 1),
    tilt=st.floats(0.0, 45.0),
    no_task=st.booleans(),
)
def test_candidates_have_probe_norm_and_are_nearly_orthogonal(m, n, seed, tilt, no_task) -> None:
    rng = np.random.default_rng(seed)
    d = None if no_task else rng.normal(size=m)
    lik = random_likelihood(2, 2, m, np.random.default_rng(0))
    prober = Prober(lik, n_candidates=n, magnitude=5.0, rng=rng, max_tilt_deg=tilt)
    C = prober.candidates(d)
    assert C.shape == (n, m)
    np.testing.assert_allclose(np.linalg.norm(C, axis=1), 5.0, rtol=1e-12)
    if d is not None:
        cos = np.abs(C @ d) / (5.0 * np.linalg.norm(d))
        assert np.all(cos <= math.sin(math.radians(tilt)) + 1e-9)


def test_two_dimensional_candidates_cover_both_perpendiculars() -> None:
    rng = np.random.default_rng(6)
    d = np.array([1.0, 0.0])
    C = candidate_directions(2, 12, d, rng, max_tilt_deg=0.0)
    np.testing.assert_allclose(np.abs(C[:, 1]), 1.0)
    assert set(np.sign(C[:, 1])) == {-1.0, 1.0}
    U = candidate_directions(2, 2000, None, rng)  # no task direction: uniform on S¹
    angles = np.arctan2(U[:, 1], U[:, 0])
    hist, _ = np.histogram(angles, bins=8, range=(-np.pi, np.pi))
    assert hist.min() > 180
    np.testing.assert_allclose(candidate_directions(2, 3, np.zeros(2), rng).shape, (3, 2))


# ----------------------------------------------------------------- Prober
@pytest.mark.parametrize("policy", ["eig", "mi", "random"])
def test_select_returns_a_consistent_choice(policy: str) -> None:
    rng = np.random.default_rng(7)
    lik = random_likelihood(4, 3, 2, rng)
    mu, var = gp_moments(4, 3, rng)
    prober = Prober(lik, policy=policy, rng=np.random.default_rng(8), random_set="candidates")
    ch = prober.select(B, mu, var, np.array([1.0, 1.0]))
    assert isinstance(ch, ProbeChoice) and ch.policy == policy
    assert ch.candidates.shape == (12, 2) and ch.scores.shape == (12,)
    np.testing.assert_array_equal(ch.u, ch.candidates[ch.index])
    assert np.linalg.norm(ch.u) == pytest.approx(5.0)
    if policy == "random":
        assert np.all(np.isnan(ch.scores)) and math.isnan(ch.score)
    else:
        assert ch.score == ch.scores.max() == ch.scores[ch.index]
    if policy == "mi":
        assert 0.0 <= ch.score <= belief_entropy(B)
    # the same seed gives the same choice, bit for bit
    again = Prober(
        lik, policy=policy, rng=np.random.default_rng(8), random_set="candidates"
    ).select(B, mu, var, np.array([1.0, 1.0]))
    np.testing.assert_array_equal(again.u, ch.u)


def test_random_policy_is_uniform_over_candidates() -> None:
    rng = np.random.default_rng(9)
    lik = random_likelihood(2, 2, 2, rng)
    mu, var = gp_moments(2, 2, rng)
    prober = Prober(lik, policy="random", n_candidates=4, rng=rng, random_set="candidates")
    counts = np.bincount([prober.select(B, mu, var, None).index for _ in range(800)], minlength=4)
    assert counts.min() > 150


@pytest.mark.parametrize("m", [2, 3])
def test_random_policy_draws_uniformly_from_the_feasible_set(m: int) -> None:
    """The paper's random variant samples U_probe = {‖δu‖ ≤ ε_probe} uniformly; the
    former draw was one of the candidates (norm ε_probe, within 15° of ⟂ the task)."""
    rng = np.random.default_rng(10)
    lik = random_likelihood(2, 2, m, rng)
    mu, var = gp_moments(2, 2, rng)
    prober = Prober(lik, policy="random", magnitude=5.0, rng=np.random.default_rng(11))
    task = np.eye(m)[0]
    U = np.array([prober.select(B, mu, var, task).u for _ in range(4000)])
    r = np.linalg.norm(U, axis=1)
    assert r.max() <= 5.0
    # uniform over the ball: P(r <= 5 q^(1/m)) = q
    for q in (0.25, 0.5, 0.75):
        assert abs(np.mean(r <= 5.0 * q ** (1.0 / m)) - q) < 0.03
    cos = np.abs(U @ task) / r
    assert np.mean(cos > math.sin(math.radians(15.0))) > 0.5  # not confined near ⟂ the task
    # every direction: the mean direction is ~0 and each half-space gets its share
    assert np.linalg.norm((U / r[:, None]).mean(axis=0)) < 0.05
    ch = prober.select(B, mu, var, None)
    assert ch.candidates.shape == (1, m) and ch.index == 0 and math.isnan(ch.score)
    with pytest.raises(ValueError, match="task_direction"):
        prober.select(B, mu, var, np.ones(m + 1))
    with pytest.raises(ValueError, match="random_set"):
        Prober(lik, policy="random", rng=rng, random_set="ball")


def test_eig_and_mi_prefer_the_discriminative_direction() -> None:
    """Only u along e_1 moves the proxy: both policies pick it among ±e_1, ±e_2."""
    lik = CompiledLikelihood(
        ProxyResponse(np.array([[1.0, 0.0], [0.0, 0.0]]), 0.1 * np.eye(2), 0.4), 0.1 * np.eye(1)
    )
    mu, var = np.zeros((1, 2)), np.full((1, 2), 0.01)
    U = 5.0 * np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0]])
    for scores in (
        moment_matched_entropy(lik, B, U, mu, var),
        mutual_information(lik, B, U, mu, var, rng=np.random.default_rng(0)),
    ):
        assert np.argmax(scores) == 1


# -------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(10)
    lik = random_likelihood(3, 2, 2, rng)
    mu, var = gp_moments(3, 2, rng)
    return lik, mu, var


@pytest.mark.parametrize(
    "b",
    [
        np.array([0.5, 0.5]),
        np.array([0.5, 0.6, -0.1]),
        np.array([0.2, 0.2, 0.2]),
        np.array([np.nan, 0.5, 0.5]),
    ],
)
def test_bad_belief(small, b) -> None:
    lik, mu, var = small
    prober = Prober(lik, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"belief_probs: expected a probability vector"):
        prober.select(b, mu, var, None)
    with pytest.raises(ValueError, match="belief_probs"):
        Prober(lik, policy="random", rng=np.random.default_rng(0)).select(b, mu, var, None)


def test_bad_gp_moments_and_task_direction(small) -> None:
    lik, mu, var = small
    prober = Prober(lik, policy="mi", rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"mu_J: expected shape \(n_p=2, n_g=3\)"):
        prober.select(B, mu.T, var, None)
    with pytest.raises(ValueError, match="mu_J: expected finite"):
        prober.select(B, np.full_like(mu, np.inf), var, None)
    with pytest.raises(ValueError, match="var_J: expected non-negative"):
        prober.select(B, mu, -var - 1.0, None)
    with pytest.raises(ValueError, match="var_J: expected finite"):
        prober.select(B, mu, np.full_like(var, np.nan), None)
    with pytest.raises(ValueError, match=r"task_direction: expected None or a finite vector"):
        prober.select(B, mu, var, np.ones(3))
    with pytest.raises(ValueError, match="task_direction"):
        prober.select(B, mu, var, np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match=r"U: expected finite probes of shape \(N_c, m=2\)"):
        moment_matched_entropy(lik, B, np.ones((4, 3)), mu, var)
    with pytest.raises(ValueError, match="n_samples"):
        mutual_information(
            lik, B, np.ones((4, 2)), mu, var, n_samples=1, rng=np.random.default_rng(0)
        )
    with pytest.raises(ValueError, match="method"):
        mutual_information_bruteforce(lik, B, np.ones(2), mu, var, method="mcmc")
    with pytest.raises(ValueError, match=r"n_g \+ n_p <= 4"):
        mutual_information_bruteforce(
            random_likelihood(3, 3, 2, np.random.default_rng(0)),
            B,
            np.ones(2),
            np.zeros((3, 3)),
            np.zeros((3, 3)),
        )


@pytest.mark.parametrize(
    "kw,name",
    [
        ({"n_candidates": 0}, "n_candidates"),
        ({"n_candidates": 2.0}, "n_candidates"),
        ({"magnitude": 0.0}, "magnitude"),
        ({"magnitude": -5.0}, "magnitude"),
        ({"magnitude": float("nan")}, "magnitude"),
        ({"policy": "greedy"}, "policy"),
        ({"rng": 0}, "rng"),
        ({"max_tilt_deg": 91.0}, "max_tilt_deg"),
        ({"max_tilt_deg": -1.0}, "max_tilt_deg"),
        ({"n_mc": 1}, "n_mc"),
    ],
)
def test_bad_prober_arguments(small, kw: dict, name: str) -> None:
    lik, _, _ = small
    args = {"rng": np.random.default_rng(0), **kw}
    with pytest.raises(ValueError, match=name):
        Prober(lik, **args)


def test_prober_needs_a_compiled_likelihood_with_m_at_least_2() -> None:
    with pytest.raises(ValueError, match="likelihood: expected a CompiledLikelihood"):
        Prober("lik", rng=np.random.default_rng(0))  # type: ignore[arg-type]
    lik1 = CompiledLikelihood(ProxyResponse(np.ones((2, 1)), np.eye(2), 0.4), np.eye(2))
    with pytest.raises(ValueError, match="m >= 2"):
        Prober(lik1, rng=np.random.default_rng(0))


# --------------------------------------------------------------- rng is required
@pytest.mark.parametrize("bad", [None, 0, np.random.RandomState(0)])
def test_rng_must_be_a_numpy_generator_everywhere(bad):
    rng = np.random.default_rng(0)
    lik = random_likelihood(2, 2, 2, rng)
    mu, var = gp_moments(2, 2, rng)
    U = np.eye(2)
    msg = r"^rng: expected a numpy.random.Generator"
    with pytest.raises(ValueError, match=msg):
        mutual_information(lik, B, U, mu, var, rng=bad)
    with pytest.raises(ValueError, match=msg):
        Prober(lik, rng=bad)
    with pytest.raises(ValueError, match=msg):
        candidate_directions(2, 4, None, bad)
    if bad is not None:  # None is the documented default (default_rng(0)) there
        with pytest.raises(ValueError, match=msg):
            mutual_information_bruteforce(lik, B, U[0], mu, var, method="sample", rng=bad)


@pytest.mark.parametrize("b", [[2.0, 0.0, 0.0], [-1.0, 1.0, 1.0], [np.nan, 0.5, 0.5], [[0.5, 0.5]]])
def test_belief_entropy_refuses_what_is_not_a_belief(b) -> None:
    """It returned −1.386 nat for [2, 0, 0] and 0.693 for [nan, .5, .5]."""
    with pytest.raises(ValueError, match="probability vector"):
        belief_entropy(b)


def test_public_probing_helpers_name_their_bad_arguments(small) -> None:
    lik, mu, var = small
    rng = np.random.default_rng(0)
    d = np.array([1.0, 0.0])
    with pytest.raises(ValueError, match="max_tilt_deg=nan"):
        P.candidate_directions(2, 3, d, rng, max_tilt_deg=float("nan"))
    with pytest.raises(ValueError, match="max_tilt_deg=95"):
        P.candidate_directions(2, 3, d, rng, max_tilt_deg=95)
    with pytest.raises(ValueError, match="n=-1"):
        P.candidate_directions(2, -1, d, rng)
    with pytest.raises(ValueError, match="m=0"):
        P.candidate_directions(0, 3, None, rng)
    two = np.ones((2, 2))
    with pytest.raises(ValueError, match=r"u: expected one probe"):
        mutual_information_bruteforce(lik, B, two, mu, var, method="sample")
    with pytest.raises(ValueError, match="n_samples=0"):
        mutual_information_bruteforce(lik, B, two[0], mu, var, method="sample", n_samples=0)
    with pytest.raises(ValueError, match="method='mc'"):
        mutual_information_bruteforce(lik, B, two[0], mu, var, method="mc")
    prober = P.Prober(lik, rng=np.random.default_rng(0), policy="random")
    with pytest.raises(ValueError, match=r"U: expected finite probes"):
        prober.scores(B, np.ones((2, 5)), mu, var)
    assert np.all(np.isnan(prober.scores(B, np.ones((4, 2)), mu, var)))
