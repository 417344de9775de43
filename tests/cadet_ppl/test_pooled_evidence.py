"""The pooled initial-window evidence (``initial_evidence = "pooled"``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal as mvn

from cadet_ppl.config import CadetConfig
from cadet_ppl.experiments.trial import TrialSpec, make_controller, make_plant
from cadet_ppl.likelihood import (
    CompiledLikelihood,
    frame_difference_rows,
    pooled_window_log_likelihoods,
)
from cadet_ppl.proxy_response import ProxyResponse


def _case(seed: int, diagonal_R: bool, n: int = 8, n_g: int = 6, n_p: int = 4, m: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n_g, m))
    X = rng.normal(size=(n_g, n_g))
    S = X @ X.T / n_g + 0.1 * np.eye(n_g)
    if diagonal_R:
        R = np.diag(rng.uniform(0.05, 0.2, size=n_p))
    else:
        Y = rng.normal(size=(n_p, n_p))
        R = 0.1 * (Y @ Y.T / n_p + np.eye(n_p))
    U = rng.normal(size=(n, m)) * 3.0
    DG = U @ A.T + rng.normal(size=(n, n_g)) * 0.3
    DP = rng.normal(size=(n, n_p)) * 0.4
    return CompiledLikelihood(ProxyResponse(A, S, 0.4), R), A, S, R, U, DG, DP


@pytest.mark.parametrize("diagonal_R", [True, False])
def test_matches_the_closed_form(diagonal_R: bool) -> None:
    lik, A, S, R, U, DG, DP = _case(3, diagonal_R)
    s2 = 0.05
    got = pooled_window_log_likelihoods(lik, U, DG, DP, s2)
    lg0 = sum(mvn.logpdf(dg, A @ u, S) for u, dg in zip(U, DG))
    lg2 = sum(mvn.logpdf(dg, 0.4 * A @ u, S) for u, dg in zip(U, DG))
    null = sum(mvn.logpdf(dp, np.zeros(len(dp)), R) for dp in DP)
    n, n_p = DP.shape
    K = np.kron(np.eye(n), R) + s2 * np.kron(U @ U.T, np.eye(n_p))
    pooled = mvn.logpdf(DP.ravel(), np.zeros(n * n_p), K)
    assert np.allclose(got, [lg0 + null, lg0 + pooled, lg2 + null], rtol=1e-10, atol=1e-8)


def test_chain_rule_of_the_sequential_predictives() -> None:
    """The pooled Coupled factor = Π_k p(Δp_k | Δp_<k) of Bayesian linear regression on u."""
    lik, _, _, R, U, DG, DP = _case(5, diagonal_R=True)
    s2 = 0.05
    got = pooled_window_log_likelihoods(lik, U, DG, DP, s2)
    null = sum(mvn.logpdf(dp, np.zeros(len(dp)), R) for dp in DP)
    seq = 0.0
    for i in range(DP.shape[1]):  # outputs are independent regressions b_i · u
        r = R[i, i]
        P = np.eye(U.shape[1]) / s2  # posterior precision
        h = np.zeros(U.shape[1])
        for u, y in zip(U, DP[:, i]):
            Sig = np.linalg.inv(P)
            seq += mvn.logpdf(y, Sig @ h @ u, r + u @ Sig @ u)
            P += np.outer(u, u) / r
            h += u * y / r
    assert got[1] - got[0] == pytest.approx(seq - null, rel=1e-9)


def test_pooling_finds_a_weak_consistent_response_and_rejects_noise() -> None:
    rng = np.random.default_rng(0)
    lik, A, _, R, U, DG, _ = _case(7, diagonal_R=True, n=10)
    B = 0.05 * rng.normal(size=(R.shape[0], U.shape[1])) + 0.06  # weak: ≈ 0.3 mm per probe
    noise = rng.normal(size=(10, R.shape[0])) * np.sqrt(np.diag(R))
    weak = pooled_window_log_likelihoods(lik, U, DG, U @ B.T + noise, 0.01)
    pure = pooled_window_log_likelihoods(lik, U, DG, noise, 0.01)
    assert weak[1] > weak[0] and pure[1] < pure[0]


def test_bad_input() -> None:
    lik, _, _, _, U, DG, DP = _case(1, diagonal_R=True)
    with pytest.raises(ValueError, match="prior_var"):
        pooled_window_log_likelihoods(lik, U, DG, DP, 0.0)
    with pytest.raises(ValueError, match="us, dgs, dps"):
        pooled_window_log_likelihoods(lik, U[:-1], DG, DP, 0.01)
    with pytest.raises(ValueError, match="CadetConfig.initial_evidence"):
        CadetConfig(initial_evidence="joint")
    assert CadetConfig().initial_evidence == CadetConfig.paper().initial_evidence == "per_cycle"


def _after_window(seed: int, density: float, **kw):
    """A pancreas_weak controller just past its N_0 initial probes (weak-scene settings)."""
    spec = TrialSpec(
        scenario="pancreas_weak",
        seed=seed,
        config=CadetConfig(
            workspace_mm=200.0, gp_outputscale=0.01, target_noise_source="initial_probes", **kw
        ),
        scenario_overrides={"adhesion_density": density},
    )
    plant = make_plant(spec)
    obs, _ = plant.reset_plant(spec.seed)
    ctrl = make_controller(spec, plant, obs)
    for _ in range(spec.config.n_initial_probes + 1):
        obs, _ = plant.apply(ctrl.step(obs).u)
    return ctrl


def test_the_controller_pools_the_initial_window() -> None:
    """pancreas_weak at density 0.6: one pooled update makes the belief Coupled."""
    beliefs = {}
    for how in ("per_cycle", "pooled"):
        ctrl = _after_window(11002, 0.6, initial_evidence=how)
        beliefs[how] = (ctrl.belief.probs.copy(), ctrl.belief.n_updates)
    assert beliefs["pooled"][1] == 1 and beliefs["per_cycle"][1] == 10
    assert beliefs["pooled"][0][1] > 0.99 > beliefs["per_cycle"][0][1]


def test_sequential_predictives_multiply_to_the_pooled_evidence() -> None:
    from cadet_ppl.likelihood import CoupledResponseEvidence

    lik, _, _, R, U, DG, DP = _case(11, diagonal_R=True)
    pooled = pooled_window_log_likelihoods(lik, U, DG, DP, 0.03)
    ev = CoupledResponseEvidence(U.shape[1], R, 0.03)
    total = 0.0
    for u, dp in zip(U, DP):
        total += ev.log_predictive(u, dp) - lik.target_null(dp)
        ev.update(u, dp)
    assert total == pytest.approx(pooled[1] - pooled[0], rel=1e-9)
    assert ev.n == len(U)
    with pytest.raises(ValueError, match="diagonal"):
        CoupledResponseEvidence(2, np.ones((4, 4)) + np.eye(4), 0.03)
    with pytest.raises(ValueError, match="prior_var"):
        CoupledResponseEvidence(2, R, -1.0)
    with pytest.raises(ValueError, match="CadetConfig.coupled_evidence"):
        CadetConfig(coupled_evidence="pooled")


def test_sequential_evidence_follows_an_adhesion_failure() -> None:
    """After the strands break the one-B predictive fails and the belief leaves Coupled."""
    from cadet_ppl.experiments.trial import run_trial

    cfg = CadetConfig(
        workspace_mm=200.0,
        gp_outputscale=0.01,
        target_noise_source="initial_probes",
        initial_evidence="pooled",
        coupled_evidence="sequential",
    )
    spec = TrialSpec(
        scenario="pancreas_weak",
        seed=11004,
        config=cfg,
        max_cycles=80,
        early_stop=False,
        scenario_overrides={"adhesion_failure_time_s": 2.0},
    )
    _, rec = run_trial(spec)
    b = np.asarray(rec.columns()["belief"])
    t = np.asarray(rec.columns()["t"])
    assert b[(t > 1.2) & (t < 2.0), 1].min() > 0.9  # Coupled before the failure
    assert b[-1, 1] < 0.1  # not Coupled at the end


def test_the_options_need_the_compiled_backend() -> None:
    for kw in ({"coupled_evidence": "sequential"}, {"initial_evidence": "pooled"}):
        with pytest.raises(ValueError, match="needs 'compiled'"):
            CadetConfig(belief_backend="pyro", **kw)
        CadetConfig(belief_backend="compiled", **kw)


def test_sequential_replay_of_the_window_equals_the_pooled_update() -> None:
    """Chain rule inside the controller: ten sequential updates = one pooled update."""
    seq = _after_window(11001, 0.2, coupled_evidence="sequential")
    pooled = _after_window(11001, 0.2, initial_evidence="pooled", coupled_evidence="sequential")
    gp = _after_window(11001, 0.2)
    assert seq.belief.n_updates == 10 and pooled.belief.n_updates == 1
    assert np.allclose(seq.belief.log_probs, pooled.belief.log_probs, atol=1e-8)
    assert not np.allclose(gp.belief.log_probs, seq.belief.log_probs, atol=1e-3)
    # both carry the window's statistics into the later updates
    assert seq.coupled_evidence.n == pooled.coupled_evidence.n == 10
    assert np.allclose(seq.coupled_evidence.H, pooled.coupled_evidence.H)


def test_frame_difference_rows() -> None:
    T = frame_difference_rows([True, False, True])
    expected = np.eye(4)
    expected[0, 1] = expected[1, 0] = expected[2, 3] = expected[3, 2] = -0.5
    np.testing.assert_array_equal(T, expected)  # a gap between responses 2 and 3
    assert frame_difference_rows([]).shape == (1, 1)
    # frames x_0..x_N with iid noise: the differences have covariance 2σ² T
    D = np.diff(np.eye(6), axis=0)  # (5, 6): Δ_k = x_{k+1} − x_k
    np.testing.assert_allclose(D @ D.T, 2.0 * frame_difference_rows([True] * 4))


def test_frame_differences_closed_form() -> None:
    """pooled_noise = "frame_differences": every mode's target factor uses T ⊗ R."""
    lik, A, S, R, U, DG, DP = _case(4, diagonal_R=True)
    s2 = 0.05
    n, n_p = DP.shape
    T = frame_difference_rows([True] * (n - 1))
    got = pooled_window_log_likelihoods(lik, U, DG, DP, s2, T)
    lg0 = sum(mvn.logpdf(dg, A @ u, S) for u, dg in zip(U, DG))
    lg2 = sum(mvn.logpdf(dg, 0.4 * A @ u, S) for u, dg in zip(U, DG))
    null = mvn.logpdf(DP.ravel(), np.zeros(n * n_p), np.kron(T, R))
    K = np.kron(T, R) + s2 * np.kron(U @ U.T, np.eye(n_p))
    pooled = mvn.logpdf(DP.ravel(), np.zeros(n * n_p), K)
    assert np.allclose(got, [lg0 + null, lg0 + pooled, lg2 + null], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(
        pooled_window_log_likelihoods(lik, U, DG, DP, s2, np.eye(n)),
        pooled_window_log_likelihoods(lik, U, DG, DP, s2),
    )
    with pytest.raises(ValueError, match="noise_rows"):
        pooled_window_log_likelihoods(lik, U, DG, DP, s2, np.eye(n - 1))
    with pytest.raises(ValueError, match="CadetConfig.pooled_noise"):
        CadetConfig(pooled_noise="ma1", initial_evidence="pooled")
    with pytest.raises(ValueError, match="CadetConfig.pooled_noise"):
        CadetConfig(pooled_noise="frame_differences")  # the window is not pooled
    assert CadetConfig().pooled_noise == CadetConfig.paper().pooled_noise == "independent"


def test_the_controller_models_shared_frames_in_the_window(monkeypatch) -> None:
    """Responses from consecutive cycles share a frame; a lost observation breaks the chain."""
    import dataclasses

    import cadet_ppl.controller as controller_module

    rows: list[np.ndarray] = []
    real = controller_module.frame_difference_rows

    def spy(adjacent):
        rows.append(np.asarray(adjacent).copy())
        return real(adjacent)

    monkeypatch.setattr(controller_module, "frame_difference_rows", spy)
    kw = {"initial_evidence": "pooled"}
    plain = _after_window(11002, 0.2, **kw)
    shared = _after_window(11002, 0.2, pooled_noise="frame_differences", **kw)
    assert plain.belief.n_updates == shared.belief.n_updates == 1
    assert not np.allclose(plain.belief.log_probs, shared.belief.log_probs, atol=1e-6)
    assert len(rows) == 1 and rows[0].tolist() == [True] * 9  # ten consecutive responses

    # the same window with the 5th observation lost (NaN): no response spans it
    spec = TrialSpec(
        scenario="pancreas_weak",
        seed=11002,
        config=CadetConfig(
            workspace_mm=200.0,
            gp_outputscale=0.01,
            target_noise_source="initial_probes",
            pooled_noise="frame_differences",
            **kw,
        ),
        scenario_overrides={"adhesion_density": 0.2},
    )
    plant = make_plant(spec)
    obs, _ = plant.reset_plant(spec.seed)
    ctrl = make_controller(spec, plant, obs)
    cycle = 0
    while ctrl.q_n == 0 and cycle < 20:
        cycle += 1
        seen = obs
        if cycle == 5:
            nan = np.full_like(obs.target_features, np.nan)
            seen = dataclasses.replace(obs, target_features=nan)
        obs, _ = plant.apply(ctrl.step(seen).u)
    assert ctrl.q_n == 1 and len(rows) == 2
    # responses end at cycles 2, 3, 4 | 7, 8, ...: cycles 5 (lost) and 6 (no previous frame)
    # give none, and the 3rd and 4th responses share no frame
    assert rows[1].tolist() == [True, True, False] + [True] * 6
