"""A small linear plant that follows the SCM's premises, for fast tests.

It is not a simulator: it realises the three transmission modes with linear
maps so that the controller's logic can be exercised in milliseconds.

- proxy response Δg = A u (+ noise); target Δp = J Δg (Coupled);
- Decoupled: Δp = 0;
- Blocked: coupled until the target's displacement along ``block_normal``
  reaches ``block_distance_mm``; from then on (engaged) a command whose
  proxy-induced target motion pushes further along the normal gives Δp = 0 and
  an attenuated proxy response ``block_attenuation · A u``; motion away from
  the obstacle behaves as Coupled and may release it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.plant import Observation

Array = NDArray[np.float64]


class LinearPlant:
    """Linear stand-in satisfying :class:`cadet_ppl.plant.Plant` (n_g = 12, n_p = 8, m = 2)."""

    action_dim = 2
    u_max_mm = 5.0
    control_period_s = 0.1

    def __init__(
        self,
        mode: str = "coupled",
        seed: int = 0,
        *,
        noise_mm: float = 0.05,
        block_attenuation: float = 0.5,
        block_distance_mm: float = 4.0,
        n_g: int = 12,
        n_p: int = 8,
    ) -> None:
        if mode not in ("decoupled", "coupled", "blocked"):
            raise ValueError(f"mode={mode!r}: expected decoupled, coupled or blocked")
        self.mode = mode
        self.seed = seed
        self.noise_mm = noise_mm
        self.block_attenuation = block_attenuation
        self.block_distance_mm = block_distance_mm
        rng = np.random.default_rng(1234)  # the tissue is fixed; the seed varies the task
        self.A = np.tile(np.eye(2), (n_g // 2, 1)) * rng.uniform(0.5, 1.0, (n_g, 1))
        self.J = np.zeros((n_p, n_g))
        for i in range(n_p // 2):  # each target point follows the mean proxy motion × 0.3
            self.J[2 * i, 0::2] = 0.3 / (n_g // 2)
            self.J[2 * i + 1, 1::2] = 0.3 / (n_g // 2)
        self.g0 = rng.normal(0, 10, n_g)
        self.p0 = rng.normal(0, 10, n_p) - 30.0
        self.block_normal = np.array([1.0, 0.0])
        self.reset_plant(seed)

    @property
    def desired_target(self) -> Array:
        return self._p_desired

    def reset_plant(self, seed: int) -> tuple[Observation, dict[str, Any]]:
        self.rng = np.random.default_rng(seed)
        ang = self.rng.uniform(-0.4, 0.4)
        move = 25.0 * np.array([np.cos(ang), np.sin(ang)])  # grasper motion that reaches p_d
        self.g, self.p = self.g0.copy(), self.p0.copy()
        self._p_desired = self.p0 + self.J @ (self.A @ move)
        self.offset = np.zeros(2)
        self.t = 0.0
        self.engaged = False
        return self._obs(), self._info(0.0)

    def _target_shift(self) -> float:
        return float((self.p - self.p0)[0::2].mean())

    def apply(self, u: Array) -> tuple[Observation, dict[str, Any]]:
        u = np.clip(np.asarray(u, dtype=float), -self.u_max_mm, self.u_max_mm)
        dg = self.A @ u
        dp = self.J @ dg
        if self.mode == "decoupled":
            dp = np.zeros_like(dp)
        elif self.mode == "blocked":
            pushing = float(dp[0::2].mean()) > 0
            at_wall = self._target_shift() + float(dp[0::2].mean()) >= self.block_distance_mm
            if pushing and (self.engaged or at_wall):
                self.engaged = True
                dg = self.block_attenuation * dg
                dp = np.zeros_like(dp)
            elif not pushing and float(dp[0::2].mean()) < -1e-9:
                self.engaged = False
        self.g = self.g + dg
        self.p = self.p + dp
        self.offset = self.offset + u
        self.t += self.control_period_s
        mean_g = float(np.mean(np.linalg.norm(dg.reshape(-1, 2), axis=1)))
        mean_p = float(np.mean(np.linalg.norm(dp.reshape(-1, 2), axis=1)))
        return self._obs(), self._info(mean_p / (mean_g + 1e-6))

    def _obs(self) -> Observation:
        n = self.noise_mm
        return Observation(
            self.g + self.rng.normal(0, n, self.g.shape),
            self.p + self.rng.normal(0, n, self.p.shape),
            self.t,
            self.offset.copy(),
        )

    def _info(self, dtr: float) -> dict[str, Any]:
        mode = self.mode
        if mode == "blocked" and not self.engaged:
            mode = "coupled"
        return {"mode": mode, "engaged": self.engaged, "dtr": dtr}
