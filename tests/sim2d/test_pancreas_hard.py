"""Physical premises of the ``pancreas_hard`` scenario (seeds >= 10000 only).

The targets come from the feasibility prototype (shared/sim-prototype.md) and
realistic endoscopic perception, never from controller outcomes:

- coupled DTR during 3–5 mm probes from rest: 0.15–0.35 (prototype 0.20);
- blocked proxy response when pushing into the engaged obstacle: 0.55–0.80 of
  the nominal (probe-fitted) response (prototype 0.67);
- decoupled DTR < 0.02 (trial mean over the probes, respiration on) and
  blocked push-in DTR < 0.03;
- tracking noise 0.3–0.5 mm per coordinate, respiration 0.5–1.0 mm at the anchors;
- a reachable coupled p_d within the ±40 mm workspace with an initial shape
  error >= 8 mm; the obstacle is engaged only by task motion, never by the
  controller's ±5 mm opposite-pair probes (checked in the worst case: along
  the path towards the obstacle).

Features are the noise-free ground truth in ``info``.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim2d import load_scenario, make_env, sample_trial
from sim2d.signatures import fit_linear_response, probe_from_rest

NAME = "pancreas_hard"
SEEDS = (10000, 10007, 10013)


def test_perception_and_disturbance_premises() -> None:
    sc = load_scenario(NAME)
    assert sc.name == NAME
    lo, hi = sc.features.noise_std_mm
    assert 0.3 <= lo <= hi <= 0.5
    assert 0.5 <= sc.disturbance.respiration_amplitude_mm <= 1.0
    for seed in range(10000, 10010):
        st = sample_trial(sc, "coupled", seed)
        assert 0.3 <= st.noise_std_mm <= 0.5
        d = st.desired_grasp_offset_mm
        assert np.all(np.abs(d) <= sc.grasper.workspace_mm)


@pytest.mark.parametrize("seed", SEEDS)
def test_decoupled_premise(seed: int) -> None:
    env = make_env(NAME, mode="decoupled", seed=seed)
    _, _, dtr, _, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "decoupled"
    assert dtr.mean() < 0.02, dtr


@pytest.mark.parametrize("seed", SEEDS)
def test_coupled_premise(seed: int) -> None:
    env = make_env(NAME, mode="coupled", seed=seed)
    _, info0 = env.reset(seed=seed)
    assert info0["shape_error_mm"] >= 8.0  # initial shape error
    U, DG, dtr, engaged, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "coupled" and not engaged.any()
    assert 0.15 <= dtr.min() and dtr.max() <= 0.35, dtr
    assert fit_linear_response(U, DG)[1] >= 0.98


@pytest.mark.parametrize("seed", SEEDS)
def test_blocked_premise(seed: int) -> None:
    env = make_env(NAME, mode="blocked", seed=seed)
    rng = np.random.default_rng(seed)
    U, DG, dtr, engaged, info = probe_from_rest(env, rng)
    assert not engaged.any(), "the obstacle must not be engaged during the N_0 probes"
    assert info["mode"] == "coupled" and 0.15 <= dtr.min()
    A, r2 = fit_linear_response(U, DG)
    assert r2 >= 0.98
    goal = env.setup.desired_grasp_offset_mm
    for _ in range(20):  # task motion towards the grasper offset that produces p_d
        u = np.clip(goal - info["grasp_offset_mm"], -5.0, 5.0)
        _, _, _, _, info = env.step(u)
        if info["engaged"]:
            break
    assert info["engaged"] and info["mode"] == "blocked"
    assert info["shape_error_mm"] > 5.5  # stopped short of p_d (beyond ε_p = 5 mm)
    u = 4.0 * goal / np.linalg.norm(goal)  # a probe pushing further in
    g0 = info["proxy_features_true"]
    _, _, _, _, info = env.step(u)
    assert info["engaged"] and info["mode"] == "blocked"
    assert info["dtr"] < 0.03, info["dtr"]
    ratio = np.linalg.norm(info["proxy_features_true"] - g0) / np.linalg.norm(u @ A)
    assert 0.55 <= ratio <= 0.80, ratio


@pytest.mark.parametrize("seed", SEEDS)
def test_worst_case_probes_never_engage(seed: int) -> None:
    """±5 mm opposite-pair probes, the first pair straight along the path to p_d."""
    env = make_env(NAME, mode="blocked", seed=seed)
    d = env.setup.desired_grasp_offset_mm
    dirs = [d / np.linalg.norm(d)]
    dirs += [v / np.linalg.norm(v) for v in np.random.default_rng(seed).normal(size=(4, 2))]
    for v in dirs:
        for u in (5.0 * v, -5.0 * v):
            _, _, _, _, info = env.step(u)
            assert not info["engaged"] and info["obstacle_gap_mm"] > 1.0, info["obstacle_gap_mm"]
