"""Measuring the physical signatures of the three modes (issue §2 of sim2d).

The premises of the paper's λ_b model are checked by probing a scene from rest
and fitting the proxy response; the tests of every scenario use these helpers.
Features are the noise-free ground truth in ``info``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def probe_from_rest(
    env: Any, rng: np.random.Generator, n: int = 10
) -> tuple[Array, Array, Array, Array, dict[str, Any]]:
    """Reset ``env`` and apply ``n`` random 3–5 mm probes in (d, −d) pairs.

    The pairing is the controller's N_0 pattern (the grasper returns to the
    start after each pair). Returns the commands U (n, 2), the noise-free proxy
    responses ΔG (n, n_g), the per-probe DTR (n,), the engagement flags (n,)
    and the last ``info``.
    """
    _, info = env.reset(seed=env.setup.seed)
    U: list[Array] = []
    DG: list[Array] = []
    dtr: list[float] = []
    engaged: list[bool] = []
    for k in range(n):
        if k % 2 == 0:
            d = rng.normal(size=2)
            u = d / np.linalg.norm(d) * rng.uniform(3.0, 5.0)
        else:
            u = -U[-1]
        g0 = info["proxy_features_true"]
        _, _, _, _, info = env.step(u)
        U.append(u)
        DG.append(info["proxy_features_true"] - g0)
        dtr.append(info["dtr"])
        engaged.append(info["engaged"])
    return np.array(U), np.array(DG), np.array(dtr), np.array(engaged), info


def fit_linear_response(U: Array, DG: Array) -> tuple[Array, float]:
    """Least-squares Δg ≈ A u (returned as Aᵀ, shape (2, n_g)) and its R²."""
    A = np.asarray(np.linalg.lstsq(U, DG, rcond=None)[0], dtype=np.float64)
    r2 = 1.0 - ((DG - U @ A) ** 2).sum() / ((DG - DG.mean(axis=0)) ** 2).sum()
    return A, float(r2)
