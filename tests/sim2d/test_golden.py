"""Golden trajectories of the pancreas scene, one per mode (tests/sim2d/data/golden.npz).

A fixed command sequence from seed 0; node positions every 3rd cycle must match to
1e-6 mm. A deliberate physics change (or a pymunk upgrade that changes the bits
but not the physics) needs a regenerated file:

    SIM2D_REGEN_GOLDEN=1 .venv/bin/python -m pytest tests/sim2d/test_golden.py

and a look at the signature tests, which say whether the physics still holds.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from sim2d import MODES, make_env

GOLDEN = Path(__file__).parent / "data" / "golden.npz"
ATOL_MM = 1e-6


def trajectory(mode: str) -> np.ndarray:
    env = make_env("pancreas", mode=mode, seed=0)
    goal = env.setup.desired_grasp_offset_mm
    rng = np.random.default_rng(0)
    out = []
    for k in range(30):
        u = np.clip(goal / 6, -5, 5) if k < 12 else rng.uniform(-5, 5, 2)
        env.step(u)
        if k % 3 == 2:
            out.append(env.scene.positions.copy())
    return np.stack(out)


def test_golden_trajectories() -> None:
    runs = {m: trajectory(m) for m in MODES}
    if os.environ.get("SIM2D_REGEN_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        np.savez_compressed(GOLDEN, **runs)
        pytest.skip("golden trajectories regenerated")
    ref = np.load(GOLDEN)
    for m in MODES:
        np.testing.assert_allclose(runs[m], ref[m], rtol=0, atol=ATOL_MM, err_msg=m)
