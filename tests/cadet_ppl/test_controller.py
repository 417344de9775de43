"""Algorithm 1 on a linear plant that follows the SCM's premises (fast, no simulator)."""

import dataclasses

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


def test_bad_task_and_arguments_are_refused_naming_the_field():
    """A p_d no observation could reach (|p| >= 1e6 mm, where observations are
    skipped) stalled the MPC silently; complex values were cut to their real part;
    seed 1.5 ran seed 1's trial and n_g 12.7 became 12."""
    for bad in (np.full(8, 1e6), np.full(8, 1e200), np.zeros(8) + 3j, ["x"] * 8):
        with pytest.raises(ValueError, match="p_desired"):
            CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=bad)
    for name, kwargs in (
        ("seed", {"seed": 1.5}),
        ("seed", {"seed": -1}),
        ("seed", {"seed": None}),
        ("n_g", {"n_g": 12.7}),
        ("n_p", {"n_p": 8.0}),
    ):
        args = {"n_g": 12, "n_p": 8, "m": 2, "p_desired": np.zeros(8), **kwargs}
        with pytest.raises(ValueError, match=name):
            CadetController(CFG, **args)
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8))
    g = np.zeros(12).astype(object)
    g[0] = "a"
    with pytest.raises(ValueError, match="proxy_features must be a real array"):
        ctrl.step(Observation(g, np.zeros(8), 0.0, np.zeros(2)))
    with pytest.raises(ValueError, match="expected an Observation"):
        ctrl.step((np.zeros(12), np.zeros(8), 0.0, np.zeros(2)))


def test_a_frozen_or_replayed_stream_holds():
    """The same observation fed again (a frozen stream: the robot moved, the sensor
    did not) was answered with u_max commands every cycle, 1350 mm in 270 cycles
    against a 40 mm workspace. An observation not newer than the last one holds."""
    plant = LinearPlant("coupled", 10006)
    obs, _ = plant.reset_plant(10006)
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=plant.desired_target)
    for _ in range(30):
        frozen = obs
        obs, _ = plant.apply(ctrl.step(obs).u)
    for t in (frozen.time_s, frozen.time_s - 0.1, float("nan"), float("inf")):
        cmd = ctrl.step(dataclasses.replace(obs, time_s=t))
        assert cmd.kind == "hold" and cmd.diagnostics["status"] == "stale_observation"
        np.testing.assert_array_equal(cmd.u, 0.0)
    assert ctrl.n_stale == 4
    assert ctrl.step(obs).diagnostics["status"] != "stale_observation"  # newer: goes on
    for _ in range(20):
        assert ctrl.step(obs).kind == "hold"  # the same one again
    with pytest.raises(ValueError, match="time_s must be a real number"):
        ctrl.step(dataclasses.replace(obs, time_s="now"))


def test_bad_grasp_offset_holds_or_raises():
    """A non-finite grasp offset leaves the workspace limit undecidable: the cycle
    holds. An offset of the wrong shape is a caller's error."""
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8))
    for k, off in enumerate((np.full(2, np.nan), np.array([np.inf, 0.0]))):
        cmd = ctrl.step(Observation(np.zeros(12), np.ones(8), 0.1 * k, off))
        assert cmd.kind == "hold" and cmd.diagnostics["status"] == "unknown_offset"
        np.testing.assert_array_equal(cmd.u, 0.0)
    for off in (np.zeros(3), 0.0):
        with pytest.raises(ValueError, match="grasp_offset_mm"):
            ctrl.step(Observation(np.zeros(12), np.ones(8), 0.0, off))
    with pytest.raises(ValueError, match="target_features must be real"):
        ctrl.step(Observation(np.zeros(12), np.ones(8) + 1j, 0.0, np.zeros(2)))


@pytest.mark.parametrize("seed", range(10010, 10016))
def test_probes_stay_in_the_workspace_at_its_corner(seed):
    """A probe whose mirror image leaves the box too is clipped to it; a grasper
    already outside the box may only move back."""
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8), seed=seed)
    w = ctrl.workspace
    rng = np.random.default_rng(seed)
    for k in range(30):
        corner = np.array([w, -w]) if k < 20 else np.array([w + 3.0, -w - 3.0])
        if k == 15:
            ctrl.belief.reset()  # an open belief: the next cycles probe
        g, p = rng.normal(size=12), rng.normal(size=8) + 10.0
        cmd = ctrl.step(Observation(g, p, 0.1 * k, corner))
        after = corner + cmd.u
        inside = np.abs(after) <= w + 1e-9
        assert np.all(inside | (np.abs(after) <= np.abs(corner)))
        assert np.all(np.abs(cmd.u) <= ctrl.u_max + 1e-12)


def test_task_limits_are_checked():
    with pytest.raises(ValueError, match="u_max_mm"):
        CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8), u_max_mm=float("nan"))
    with pytest.raises(ValueError, match="n_initial_probes"):
        CadetController(CFG.replace(n_initial_probes=3), n_g=12, n_p=8, m=2, p_desired=np.zeros(8))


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


def test_recheck_conditions():
    """recheck_cycles: a probe pair after that many still task cycles, once the trial
    has read Coupled, while a confident Decoupled belief holds the MPC still away
    from p_d; 20 cycles by default, off (0) in the paper's configuration."""
    assert CadetConfig().recheck_cycles == 20 and CadetConfig.paper().recheck_cycles == 0
    assert not _blocked_controller(recheck_cycles=0)._recheck_due()
    ctrl = _blocked_controller(recheck_cycles=3)
    ctrl._still_cycles = 5
    ctrl._coupled_seen = True
    assert not ctrl._recheck_due()  # Blocked: a probe would load the obstacle
    ctrl.belief.update_log_likelihoods([60.0, 0.0, 0.0])
    assert ctrl.belief.map_mode() == 0 and ctrl._recheck_due()
    ctrl._coupled_seen = False
    assert not ctrl._recheck_due()  # never read Coupled: Algorithm 1's stop stands
    ctrl._coupled_seen = True
    ctrl._still_cycles = 2
    assert not ctrl._recheck_due()  # not yet
    ctrl._still_cycles = 3
    ctrl._e_t = 4.0
    assert not ctrl._recheck_due()  # inside ε_p the settlement test decides
    ctrl._e_t = 10.0
    assert ctrl._recheck_due()
    ctrl.belief.update_log_likelihoods([0.0, 200.0, 0.0])
    assert ctrl.belief.map_mode() == 1 and not ctrl._recheck_due()
    quiet = _blocked_controller(recheck_cycles=3, policy="none")
    quiet.belief.update_log_likelihoods([60.0, 0.0, 0.0])
    quiet._coupled_seen, quiet._still_cycles = True, 3
    assert not quiet._recheck_due()  # no probing policy
    for bad in (-1, 2.5, True, "20"):
        with pytest.raises(ValueError, match="recheck_cycles"):
            CFG.replace(recheck_cycles=bad)


@pytest.mark.parametrize("resets", [True, False])
def test_probe_resets_settlement_option(resets):
    """A probe (mode or excitation) restarts n_s by default; Algorithm 1 (the
    paper's form, False) changes n_s on MPC cycles only."""
    plant = LinearPlant("coupled", 10006)
    obs, _ = plant.reset_plant(10006)
    cfg = CFG.replace(probe_resets_settlement=resets)
    ctrl = CadetController(cfg, n_g=12, n_p=8, m=2, p_desired=plant.desired_target)
    for _ in range(11):  # the N_0 initial probes and their responses: P_n and the prober
        obs, _ = plant.apply(ctrl.step(obs).u)
    assert ctrl.q_n == 1 and ctrl.prober is not None
    g, p, off = obs.proxy_features, obs.target_features, obs.grasp_offset_mm
    for probe in (lambda: ctrl._probe(g, p, off), lambda: ctrl._excite(np.eye(2)[0], p, off)):
        ctrl.settlement.count = 7
        assert probe().kind == "probe"
        assert ctrl.settlement.count == (0 if resets else 7)
    assert CadetConfig.paper().probe_resets_settlement is False


def _warmed_up(**cfg):
    """A controller past its N_0 initial probes on a coupled linear plant."""
    plant = LinearPlant("coupled", 10006)
    obs, _ = plant.reset_plant(10006)
    ctrl = CadetController(CFG.replace(**cfg), n_g=12, n_p=8, m=2, p_desired=plant.desired_target)
    for _ in range(11):
        obs, _ = plant.apply(ctrl.step(obs).u)
    assert ctrl.q_n == 1 and ctrl.belief.map_mode() == 1
    return ctrl, obs


@pytest.mark.parametrize("policy", ["eig", "none"])
def test_policy_none_makes_no_excitation_probes(policy):
    """`policy = "none"` is the paper's no-probing variant ("only task-directed
    control responses"): a coupling-excitation probe the learnt model asks for is
    not made (it was, under the default excite_coupling)."""
    ctrl, obs = _warmed_up(policy=policy)
    assert ctrl.config.excite_coupling
    ctrl._excitation_direction = lambda M0: np.array([1.0, 0.0])  # the model asks for one
    cmd = ctrl.step(obs)
    if policy == "none":
        assert cmd.kind == "task" and ctrl.excitations == 0
    else:
        assert cmd.diagnostics["status"] == "excite" and ctrl.excitations == 1


def test_gp_bound_and_pinv_cut_off_are_config_fields():
    """The paper's unbounded 𝒟_t and plain ΔG† are reachable from the config."""
    ctrl = CadetController(CFG, n_g=12, n_p=8, m=2, p_desired=np.zeros(8))
    assert ctrl.gp.max_train == 50 and ctrl.gp.pinv_rcond == 1e-3
    paper = CadetController(
        CadetConfig.paper(pinv_atol_mm=0.0, pinv_rcond=0.0),
        n_g=12,
        n_p=8,
        m=2,
        p_desired=np.zeros(8),
    )
    assert paper.gp.max_train is None and paper.gp.pinv_rcond == 0.0
    assert paper.gp.pinv_atol == 0.0
    for name, bad in (("gp_max_points", -1), ("gp_max_points", 2.5), ("pinv_rcond", 1.0)):
        with pytest.raises(ValueError, match=name):
            CFG.replace(**{name: bad})
    with pytest.raises(ValueError, match="random_probes"):
        CFG.replace(random_probes="ball")


def test_recheck_bookkeeping():
    """A confident Coupled belief resets the doubling; the pair's second half comes
    before anything else, Algorithm 1's probes included; only still task cycles
    count towards the wait."""
    ctrl, obs = _warmed_up()
    later = (dataclasses.replace(obs, time_s=obs.time_s + 0.1 * k) for k in range(3))
    ctrl._recheck_round = 3
    ctrl.step(next(later))
    assert ctrl._recheck_round == 0
    back = np.array([1.5, -2.0])
    ctrl._recheck_return = back.copy()
    ctrl.belief.reset()  # an open belief: Algorithm 1 would probe now
    cmd = ctrl.step(next(later))
    assert cmd.diagnostics["status"] == "recheck" and ctrl._recheck_return is None
    np.testing.assert_array_equal(cmd.u, back)
    ctrl._still_cycles = 5
    ctrl.settlement.count = ctrl.settlement.n_cycles  # settled: the next cycle holds
    assert ctrl.step(next(later)).kind == "hold" and ctrl._still_cycles == 0


def _lost_and_restored(recheck_cycles, seed=10005, lost=(11, 40)):
    """A coupled linear plant whose transmission is lost for cycles ``lost`` and then
    restored in place (the target does not move when it comes back)."""
    plant = LinearPlant("coupled", seed)
    obs, _ = plant.reset_plant(seed)
    cfg = CFG.replace(recheck_cycles=recheck_cycles, settle_error_mm=1.0)
    ctrl = CadetController(
        cfg, n_g=12, n_p=8, m=2, p_desired=plant.desired_target, u_max_mm=5.0, seed=seed
    )
    statuses = []
    for k in range(150):
        plant.mode = "decoupled" if lost[0] <= k < lost[1] else "coupled"
        cmd = ctrl.step(obs)
        statuses.append(cmd.diagnostics["status"])
        if ctrl.settled:
            break
        obs, _ = plant.apply(cmd.u)
    return ctrl, statuses


def test_recheck_finds_a_restored_transmission():
    """Algorithm 1 stops for good once the lost transmission reads Decoupled; the
    re-check probes find it restored and the task finishes."""
    paper, _ = _lost_and_restored(0)
    assert not paper.settled and paper._e_t > 1.0 and paper.probes == 0
    ctrl, statuses = _lost_and_restored(10, lost=(11, 60))
    at = [k for k, s in enumerate(statuses) if s == "recheck"]
    # pairs after 10, then 20 still cycles (the interval doubles while it stays lost)
    assert at[:4] == [at[0], at[0] + 1, at[0] + 22, at[0] + 23] and at[0] >= 11 + 10
    assert ctrl.rechecks >= 1 and ctrl.probes == 0  # re-checks are not mode probes
    assert ctrl.settled and ctrl._e_t <= 1.0 and ctrl.belief.map_mode() == 1


class _LostPlant(LinearPlant):
    """Coupled until its 12th command, Decoupled from then on (an adhesion failure)."""

    def apply(self, u):
        self.n = getattr(self, "n", 0) + 1
        self.mode = "decoupled" if self.n >= 12 else "coupled"
        return super().apply(u)


@pytest.mark.parametrize("recheck", [0, 10])
def test_early_stop_waits_for_an_armed_recheck(recheck):
    """The runner's quiescence stop cuts a trial only when the controller will not
    act again on its own: an armed re-check keeps the trial running until the
    last one that fits before the cycle limit, and nothing is cut that a full-length
    run would have done."""
    cfg = CFG.replace(recheck_cycles=recheck, settle_error_mm=1.0)
    spec = TrialSpec(mode="coupled", seed=10005, config=cfg, max_cycles=120)
    summary, _ = run_trial(spec, plant=_LostPlant("coupled", 10005))
    full, _ = run_trial(
        dataclasses.replace(spec, early_stop=False), plant=_LostPlant("coupled", 10005)
    )
    assert full["cycles"] == 120 and summary["rechecks"] == full["rechecks"]
    if recheck:
        # re-checks after 10, 20 and 40 still cycles; the next (80) cannot come in time
        assert summary["rechecks"] == 3 and 100 < summary["cycles"] < 120
    else:
        assert summary["cycles"] < 60 and summary["rechecks"] == 0


def test_cycles_to_recheck():
    """The still cycles left before the armed re-check; None when none is armed."""
    ctrl = _blocked_controller(recheck_cycles=3)
    ctrl._coupled_seen, ctrl._e_t = True, 10.0
    assert ctrl.cycles_to_recheck is None  # Blocked MAP: not armed
    ctrl.belief.update_log_likelihoods([60.0, 0.0, 0.0])
    assert ctrl.cycles_to_recheck == 3
    ctrl._still_cycles = 2
    assert ctrl.cycles_to_recheck == 1
    ctrl._recheck_round, ctrl._still_cycles = 2, 5  # the wait doubles: 3 · 2² = 12
    assert ctrl.cycles_to_recheck == 7
    ctrl._still_cycles = 40
    assert ctrl.cycles_to_recheck == 0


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
