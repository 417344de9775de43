"""Algorithm 1 on a linear plant that follows the SCM's premises (fast, no simulator)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cadet_ppl.config import CadetConfig
from cadet_ppl.controller import CadetController
from cadet_ppl.experiments.trial import TrialSpec, run_trial
from cadet_ppl.linear_plant import LinearPlant
from cadet_ppl.plant import Observation

CFG = CadetConfig(target_noise_mm=0.1, planner="osqp")


def _run(mode, seed, **cfg):
    spec = TrialSpec(mode=mode, seed=seed, config=CFG.replace(**cfg), max_cycles=150)
    return run_trial(spec, plant=LinearPlant(mode, seed))


@pytest.mark.parametrize("mode", ["decoupled", "coupled", "blocked"])
def test_identifies_each_mode(mode):
    summary, rec = _run(mode, 10000)
    assert summary["identified_mode"] == mode
    kinds = rec.columns()["kind"]
    assert list(kinds[:10]) == [0] * 10  # N_0 initial probes first
    if mode == "coupled":
        assert summary["final_error_mm"] < 0.5 * summary["initial_error_mm"]


def test_initial_probes_have_probe_magnitude_and_return_to_start():
    _, rec = _run("decoupled", 10001)
    u = rec.columns()["u"][:10]
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 5.0)
    np.testing.assert_allclose(u.sum(axis=0), 0.0, atol=1e-12)


def test_same_seed_same_trial_bit_for_bit():
    a = _run("coupled", 10002)[1].columns()
    b = _run("coupled", 10002)[1].columns()
    for k in ("u", "belief", "g", "p"):
        np.testing.assert_array_equal(a[k], b[k])


def test_no_probing_variant_only_initial_probes():
    summary, rec = _run("blocked", 10003, policy="none")
    assert summary["probes"] == 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=20, max_size=20),
    st.integers(0, 3),
)
def test_never_exceeds_limits_whatever_it_is_fed(values, scale):
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8), u_max_mm=2.0)
    rng = np.random.default_rng(len(values))
    for k in range(25):
        g = rng.normal(size=12) * 10**scale
        p = rng.normal(size=8) * 10**scale
        if k % 3 == 0:
            g[: len(values) % 12] = values[: len(values) % 12]
        cmd = ctrl.step(Observation(g, p, 0.1 * k, np.zeros(2)))
        assert cmd.u.shape == (2,) and np.all(np.isfinite(cmd.u))
        assert np.all(np.abs(cmd.u) <= 2.0 + 1e-12)


def test_bad_observation_shape():
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8))
    with pytest.raises(ValueError, match="observation"):
        ctrl.step(Observation(np.zeros(10), np.zeros(8), 0.0, np.zeros(2)))
    with pytest.raises(ValueError, match="p_desired"):
        CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(7))


class _RefusingPlant(LinearPlant):
    """Coupled plant that holds (applies nothing) on cycles 12-30, like a robot in PAUSED."""

    def apply(self, u):
        self.n = getattr(self, "n", 0) + 1
        return super().apply(np.zeros(2) if 12 <= self.n <= 30 else u)


@pytest.mark.parametrize("attribution,expect_blocked", [("applied", False), ("commanded", True)])
def test_refused_commands_do_not_read_as_blocked(attribution, expect_blocked):
    spec = TrialSpec(
        mode="coupled",
        seed=10004,
        max_cycles=32,
        early_stop=False,
        config=CFG.replace(response_action=attribution),
    )
    _, rec = run_trial(spec, plant=_RefusingPlant("coupled", 10004))
    went_blocked = bool((rec.columns()["belief"][12:, 2] > 0.5).any())
    assert went_blocked == expect_blocked


@pytest.mark.parametrize("source", ["config", "initial_probes"])
def test_target_noise_source(source):
    """R_noise: fixed from the config (paper) or estimated from the N_0 responses."""
    plant = LinearPlant("coupled", 10005, noise_mm=0.4)
    ctrl = CadetController(
        CFG.replace(target_noise_source=source), n_g=12, n_p=8, m=2, p_desired=plant.desired_target
    )
    obs, _ = plant.reset_plant(10005)
    for _ in range(11):
        obs, _ = plant.apply(ctrl.step(obs).u)
    assert ctrl.q_n == 1
    sigma = np.sqrt(np.diag(ctrl.R))
    if source == "config":
        np.testing.assert_allclose(sigma, 0.1)
    else:  # Δp differences two noisy frames: effective noise ≈ √2 · 0.4 mm
        np.testing.assert_allclose(sigma, sigma[0])
        assert 0.35 < sigma[0] < 0.85


def test_belief_ignores_near_passive_responses():
    """belief_min_action_mm: responses to smaller actions leave the belief alone."""
    frozen = _run("coupled", 10006, belief_min_action_mm=1e3)[1].columns()["belief"]
    np.testing.assert_array_equal(frozen[11:], np.repeat(frozen[11:12], len(frozen) - 11, 0))
    paper = _run("coupled", 10006, belief_min_action_mm=0.0)[1].columns()["belief"]
    assert np.ptp(paper[11:], axis=0).max() > 0
    # with a sticky transition, time still passes on skipped cycles while the
    # robot is stalled away from p_d (a Decoupled target never reaches it): the
    # predict step alone pulls the belief towards uniform
    cols = _run("decoupled", 10006, belief_min_action_mm=1e3, transition_epsilon=0.1)[1].columns()
    assert np.all(cols["error"][11:40] > 5.0)
    h = cols["entropy"][11:40]
    assert np.all(np.diff(h) >= -1e-12) and h[-1] > h[0] + 0.5
    # at the goal it does not: the settlement window is not broken by probes
    at_goal = _run("coupled", 10006, belief_min_action_mm=1e3, transition_epsilon=0.1)
    assert at_goal[0]["settled"]


def test_effort_weight_scales_with_the_unweighted_control_jacobian():
    """control_weight_scale: R relative to σ_max(μ Ĵ_g)² (default) or absolute (paper's form)."""
    M0 = np.zeros((8, 2))
    M0[0, 0], M0[1, 1] = 0.3, 0.1
    scaled = CadetController(
        CFG.replace(control_weight=2.0), n_g=12, n_p=8, m=2, p_desired=np.zeros(8)
    )
    # the effort weight reads the unweighted μ Ĵ_g; the belief weight b1 scales M only
    assert scaled._effort_weight(M0) == pytest.approx(2.0 * 0.09)
    M, w = scaled._task_jacobian(M0)
    np.testing.assert_allclose(M, w * M0)
    assert scaled._effort_weight(np.zeros((8, 2))) == pytest.approx(2.0 * 1e-4)
    absolute = CadetController(
        CFG.replace(control_weight=2.0, control_weight_scale="absolute"),
        n_g=12,
        n_p=8,
        m=2,
        p_desired=np.zeros(8),
    )
    assert absolute._effort_weight(M0) == 2.0


def test_jacobian_min_pairs_reaches_the_gp():
    ctrl = CadetController(
        CFG.replace(jacobian_min_pairs=3), n_g=12, n_p=8, m=2, p_desired=np.zeros(8)
    )
    assert ctrl.gp.min_pairs == 3
    paper = CadetConfig.paper(planner="osqp")
    assert CadetController(paper, n_g=12, n_p=8, m=2, p_desired=np.zeros(8)).gp.min_pairs == 10
    with pytest.raises(ValueError, match="jacobian_min_pairs"):
        CFG.replace(jacobian_min_pairs=11)


def _blocked_controller(**cfg):
    ctrl = CadetController(CFG.replace(**cfg), n_g=12, n_p=8, m=2, p_desired=np.zeros(8))
    ctrl.belief.update_log_likelihoods([-30.0, -30.0, 0.0])  # MAP: Blocked
    ctrl._e_t = 10.0  # away from p_d
    return ctrl


def test_release_test_conditions():
    """release_motion_mm: only a target that moves while the robot stands still,
    before the trial settles, under a confident belief in which nothing the robot
    does moves it."""
    still, moved = np.zeros(2), np.full(8, 1.5)  # every feature 2.1 mm
    ctrl = _blocked_controller()
    assert ctrl.config.release_motion_mm == 1.8  # the default
    assert ctrl._released(still, moved)
    assert not ctrl._released(still, 0.5 * moved)  # 1.06 mm: within the noise
    assert not ctrl._released(np.array([0.7, 0.0]), moved)  # the robot moved (> ε_u)
    assert ctrl._released(np.array([0.6, 0.0]), moved)  # ‖u‖ ≤ ε_u counts as still
    ctrl._e_t = 4.0
    assert ctrl._released(still, moved)  # inside ε_p too: the task is not over
    ctrl.settlement.count = ctrl.settlement.n_cycles
    assert not ctrl._released(still, moved)  # settled: the trial holds
    assert not _blocked_controller(release_motion_mm=0.0)._released(still, moved)
    decoupled = _blocked_controller()
    decoupled.belief.update_log_likelihoods([60.0, 0.0, 0.0])
    assert decoupled.belief.map_mode() == 0 and decoupled._released(still, moved)
    coupled = _blocked_controller()
    coupled.belief.update_log_likelihoods([0.0, 60.0, 0.0])
    assert not coupled._released(still, moved)  # Coupled explains a moving target
    assert CadetConfig.paper().release_motion_mm == 0.0


@pytest.mark.parametrize("variant", ["full", "direct_gp_update"])
def test_release_test_reopens_the_belief_and_feeds_nothing(variant):
    ctrl = _blocked_controller(variant=variant)
    ctrl.q_n = 1  # past the initial window
    ctrl._digest(np.zeros(2), np.zeros(12), np.full(8, 1.5), np.zeros(12))
    np.testing.assert_allclose(ctrl.belief.probs, 1 / 3)
    assert ctrl.release_resets == 1 and ctrl.belief.entropy() > ctrl.config.entropy_threshold
    assert ctrl.gp.n_window == 0  # no pair admitted, not even by the ungated variant
    ctrl._digest(np.zeros(2), np.zeros(12), np.full(8, 1.5), np.zeros(12))
    assert ctrl.release_resets == 1  # an open belief is not reopened (Algorithm 1 probes it)
