"""The three physical signatures of the modes (issue §2), on the default pancreas scene.

These are the premises of the paper's λ_b model: if they fail, the simulator
is wrong, not the test. Features are the noise-free ground truth in ``info``.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim2d import make_env
from sim2d.signatures import fit_linear_response, probe_from_rest

SEEDS = range(4)


@pytest.mark.parametrize("seed", SEEDS)
def test_decoupled_signature(seed: int) -> None:
    env = make_env("pancreas", mode="decoupled", seed=seed)
    U, DG, dtr, _, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "decoupled" and info["adhesion_intact"] == 0
    assert dtr.max() < 0.01, dtr
    assert fit_linear_response(U, DG)[1] >= 0.98


@pytest.mark.parametrize("seed", SEEDS)
def test_coupled_signature(seed: int) -> None:
    env = make_env("pancreas", mode="coupled", seed=seed)
    U, DG, dtr, engaged, info = probe_from_rest(env, np.random.default_rng(seed))
    assert info["mode"] == "coupled" and not engaged.any()
    assert dtr.min() >= 0.08, dtr
    assert fit_linear_response(U, DG)[1] >= 0.98


@pytest.mark.parametrize("seed", SEEDS)
def test_blocked_signature(seed: int) -> None:
    env = make_env("pancreas", mode="blocked", seed=seed)
    rng = np.random.default_rng(seed)
    U, DG, dtr, engaged, info = probe_from_rest(env, rng)
    assert not engaged.any(), "the obstacle must not be engaged during the N_0 probes"
    assert info["mode"] == "coupled" and dtr.min() >= 0.08
    A, r2 = fit_linear_response(U, DG)
    assert r2 >= 0.98
    # task motion towards the grasper offset that produces p_d
    goal = env.setup.desired_grasp_offset_mm
    for _ in range(20):
        u = np.clip(goal - info["grasp_offset_mm"], -5.0, 5.0)
        _, _, _, _, info = env.step(u)
        if info["engaged"]:
            break
    assert info["engaged"] and info["mode"] == "blocked"
    assert info["shape_error_mm"] > 6.0  # stopped short of p_d (beyond ε_p = 5 mm)
    # a probe pushing further in
    u = 4.0 * goal / np.linalg.norm(goal)
    g0 = info["proxy_features_true"]
    _, _, _, _, info = env.step(u)
    assert info["engaged"] and info["mode"] == "blocked"
    assert info["dtr"] < 0.02, info["dtr"]
    ratio = np.linalg.norm(info["proxy_features_true"] - g0) / np.linalg.norm(u @ A)
    assert ratio <= 0.75, ratio
    assert info["contact_force"] > 0.0


def test_blocking_is_directional() -> None:
    """Pulling back away from the obstacle releases it: Coupled again."""
    env = make_env("pancreas", mode="blocked", seed=0)
    goal = env.setup.desired_grasp_offset_mm
    info = {"engaged": False, "grasp_offset_mm": np.zeros(2)}
    while not info["engaged"]:
        _, _, _, _, info = env.step(np.clip(goal - info["grasp_offset_mm"], -5, 5))
    _, _, _, _, info = env.step(-5.0 * goal / np.linalg.norm(goal))
    assert not info["engaged"] and info["mode"] == "coupled" and info["dtr"] > 0.08


def test_mesentery_transmits_less() -> None:
    """The compliant colon/mesentery scene has a lower coupled DTR than the pancreas."""
    dtrs = {}
    for name in ("pancreas", "mesentery"):
        env = make_env(name, mode="coupled", seed=0)
        dtrs[name] = probe_from_rest(env, np.random.default_rng(0))[2].mean()
    assert 0.08 <= dtrs["mesentery"] < dtrs["pancreas"]
