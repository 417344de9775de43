"""Jacobian-based shape servoing (Navarro-Alarcon, Liu, Romero, Li, IEEE T-RO 29(6), 2013).

Model-free visual servoing of deformation: the deformation Jacobian between
end-effector motion Δr (here the grasper command u) and the controlled
features s (here the *target* features p) is estimated online by the Broyden
update and inverted by a proportional law:

.. math::

    \\hat J \\leftarrow \\hat J + \\alpha\\,
        \\frac{(\\Delta s - \\hat J \\Delta r)\\,\\Delta r^\\top}{\\Delta r^\\top \\Delta r}
    \\quad(\\text{skipped when } \\|\\Delta r\\| \\approx 0),
    \\qquad
    \\Delta r = -\\lambda\\, \\hat J^{+} (s - s^*)\\ \\text{(saturated)}.

Reading and choices (documented):

* Ĵ is initialised by least squares over the N_0 shared exploratory moves
  (Ĵ₀ = ΔS ΔR⁺); the paper initialises it from small exploratory motions too.
* The update is :class:`cadet_ppl.proxy_jacobian.BroydenJacobian` (the same
  class CADeT uses for Ĵ_g) with α = ``config.broyden_alpha``.
* Ĵ⁺ is a truncated pseudo-inverse (singular values below 1e-3·σ_max dropped).
* λ = ``gain`` (default 0.5; chosen on tuning seeds ≥ 10000 only).
"""

from __future__ import annotations

import numpy as np

from cadet_ppl.baselines._common import (
    PINV_RCOND,
    Array,
    BaselineController,
    Sample,
    least_squares_jacobian,
)
from cadet_ppl.proxy_jacobian import BroydenJacobian

DEFAULT_GAIN = 0.5


class JacobianBasedController(BaselineController):
    """Broyden-updated deformation Jacobian and Δr = −λ Ĵ⁺ (s − s*).

    Args:
        gain: λ > 0, the proportional gain of the servo law.
        **kwargs: see :class:`~cadet_ppl.baselines._common.BaselineController`.
    """

    name = "jacobian_based"

    def __init__(self, config, *, gain: float = DEFAULT_GAIN, **kwargs) -> None:
        super().__init__(config, **kwargs)
        if not gain > 0:
            raise ValueError(f"gain={gain!r}: expected a number > 0")
        self.gain = float(gain)
        self.jacobian: BroydenJacobian | None = None

    def initialise(self, samples: list[Sample]) -> None:
        us = np.array([s[0] for s in samples])
        dps = np.array([s[2] for s in samples])
        self.jacobian = BroydenJacobian(
            least_squares_jacobian(us, dps),
            alpha=self.config.broyden_alpha,
            min_step=self.config.broyden_min_step_mm,
        )

    def observe(self, sample: Sample) -> None:
        assert self.jacobian is not None
        u, _, dp, _, _ = sample
        self.jacobian.update(u, dp)

    def control(self, g: Array, p: Array, offset: Array) -> Array:
        assert self.jacobian is not None
        J_pinv = np.linalg.pinv(self.jacobian.J, rcond=PINV_RCOND)
        return -self.gain * J_pinv @ (p - self.p_desired)
