"""Physical premises of the ``pancreas_weak`` scenario (seeds >= 10000 only).

The targets come from the paper's reported transmission range and from
pancreas_hard's perception premises, never from controller outcomes:

- the coupling strength is set by the adhesion density: the settled DTR of
  the proxy and target features rises with the share of adhesion strands
  kept, from ~0.05 at density 0.2 to ~0.16 at 1.0 (the paper's Table
  comparison: average DTR 3.9–11.3 %); the same in the pymunk scene during
  3–5 mm probes from rest;
- decoupled DTR < 0.02 (respiration on);
- tracking noise 0.3–0.5 mm per coordinate (as pancreas_hard);
- every coupled task, at every density from 0.2, starts outside ε_p = 5 mm,
  and its p_d is reached by a grasper offset inside the ±200 mm workspace;
  no adhesion strand breaks on the way;
- an engaged obstacle stops the target (push-in DTR < 0.03), but the strands
  are too weak to load the proxy: its response stays within 10 % of the
  nominal one, so Blocked looks like Decoupled to the proxy (the λ_b
  premise of eq. L=2 does not hold here, by design of the physics).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim2d import load_scenario, make_env, sample_trial
from sim2d.signatures import fit_linear_response, probe_from_rest
from sim2d.softbody import static_displacement, stiffness_matrix

NAME = "pancreas_weak"
SEEDS = (10000, 10007, 10013)
EPS_P = 5.0


def _settled_dtr(st) -> float:
    """Settled DTR (mean target / mean proxy feature displacement) per unit grasper motion."""
    L = stiffness_matrix(
        st.n_nodes,
        np.vstack([st.edges, st.adhesion]),
        np.r_[st.edge_k, np.full(len(st.adhesion), st.adhesion_k)],
        st.anchor_k,
    )
    unit = static_displacement(L, st.grasp, np.tile([1.0, 0.0], (len(st.grasp), 1)))[:, 0]
    return float(unit[st.target_features].mean() / unit[st.proxy_features].mean())


def test_density_sets_the_coupling_strength() -> None:
    sc = load_scenario(NAME)
    means = []
    for density, lo, hi in ((0.2, 0.03, 0.09), (0.6, 0.09, 0.16), (1.0, 0.12, 0.2)):
        s = sc.with_overrides({"randomization.adhesion_density": [density, density]})
        dtr = [_settled_dtr(sample_trial(s, "coupled", seed)) for seed in range(10000, 10020)]
        assert lo <= min(dtr) and max(dtr) <= hi, (density, min(dtr), max(dtr))
        means.append(np.mean(dtr))
    assert means[0] < 0.5 * means[1] < means[2]


def test_tasks_start_outside_eps_and_stay_in_the_workspace() -> None:
    sc = load_scenario(NAME)
    lo, hi = sc.features.noise_std_mm
    assert 0.3 <= lo <= hi <= 0.5
    for density in (0.2, 1.0):
        s = sc.with_overrides({"randomization.adhesion_density": [density, density]})
        for seed in range(10000, 10020):
            st = sample_trial(s, "coupled", seed)
            p0 = st.rest[st.target_features]
            e0 = np.linalg.norm(st.desired_target.reshape(-1, 2) - p0, axis=1).mean()
            assert e0 > EPS_P, (density, seed, e0)
            assert np.all(np.abs(st.desired_grasp_offset_mm) <= sc.grasper.workspace_mm)


def drive_to_goal(env, info, *, stop_when_engaged: bool = False):
    """Drive the grasper (≤ 5 mm a cycle, 60 cycles) to the offset that produces p_d."""
    goal = env.setup.desired_grasp_offset_mm
    for _ in range(60):
        _, _, _, _, info = env.step(np.clip(goal - info["grasp_offset_mm"], -5.0, 5.0))
        if stop_when_engaged and info["engaged"]:
            break
    return info


@pytest.mark.parametrize("seed", SEEDS)
def test_decoupled_premise(seed: int) -> None:
    env = make_env(NAME, mode="decoupled", seed=seed)
    _, _, dtr, _, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "decoupled"
    assert dtr.mean() < 0.02, dtr


@pytest.mark.parametrize("seed", SEEDS)
def test_coupled_premise(seed: int) -> None:
    env = make_env(NAME, mode="coupled", seed=seed, adhesion_density=1.0)
    U, DG, dtr, engaged, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "coupled" and not engaged.any()
    assert 0.08 <= dtr.min() and dtr.max() <= 0.25, dtr
    assert fit_linear_response(U, DG)[1] >= 0.98
    info = drive_to_goal(env, info)
    assert info["mode"] == "coupled"
    n_strands = len(env.setup.adhesion)
    assert info["adhesion_intact"] == n_strands == 10, "a strand broke on the way to p_d"
    assert info["shape_error_mm"] < 1.5


@pytest.mark.parametrize("seed", SEEDS)
def test_blocked_stops_the_target_but_not_the_proxy(seed: int) -> None:
    env = make_env(NAME, mode="blocked", seed=seed, adhesion_density=1.0)
    U, DG, _, engaged, info = probe_from_rest(env, np.random.default_rng(seed))
    assert not engaged.any(), "the obstacle must not be engaged during the N_0 probes"
    A, _ = fit_linear_response(U, DG)
    info = drive_to_goal(env, info, stop_when_engaged=True)
    assert info["engaged"] and info["mode"] == "blocked"
    goal = env.setup.desired_grasp_offset_mm
    assert info["shape_error_mm"] > EPS_P
    u = 4.0 * goal / np.linalg.norm(goal)  # a probe pushing further in
    g0 = info["proxy_features_true"]
    _, _, _, _, info = env.step(u)
    assert info["engaged"] and info["mode"] == "blocked"
    assert info["dtr"] < 0.03, info["dtr"]
    ratio = np.linalg.norm(info["proxy_features_true"] - g0) / np.linalg.norm(u @ A)
    assert 0.9 <= ratio <= 1.1, ratio
