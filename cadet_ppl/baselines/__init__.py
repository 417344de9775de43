"""The paper's comparison controllers (§VII-F), behind one factory.

``make_baseline(name, config, *, plant, n_g, n_p, m, p_desired, u_max_mm, workspace_mm, seed)``
returns a controller with CADeT's interface (``step(obs) -> Command``,
``settled``, ``probes``). None uses mode inference. All start with the same
N_0 exploratory moves as CADeT, settle by eq. settlement_condition and never
emit |u|∞ > u_max (see :mod:`cadet_ppl.baselines._common`).

=================  ============================================================
``jacobian_based``  Navarro-Alarcon et al. 2013: Broyden Ĵ, Δr = −λ Ĵ⁺(s − s*)
``online_gpr``      Hu et al. 2018 (FO-GPR): GP Δs → Δr, bounded active set,
                    O(M²) inverse updates, redundant-point removal
``gp_wrm``          Hu et al. 2023 (our reading): GP from the displacement of
                    proxy points around the grasp to target motion
``fem_based``       a nominal (non-randomised) mass-spring model inverted
                    (stand-in for Saghour et al. 2025)
=================  ============================================================

Gains: every baseline uses λ = 0.5 (:data:`DEFAULT_GAINS`). Tune only on
seeds ≥ 10000 (``cadet eval baselines --seed-offset 10000``).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from cadet_ppl.baselines._common import BaselineController, keep_in_workspace, saturate
from cadet_ppl.baselines.fem_based import FEMBasedController, nominal_target_jacobian
from cadet_ppl.baselines.gp_inverse import GPActiveSet
from cadet_ppl.baselines.gp_wrm import GPWRMController
from cadet_ppl.baselines.jacobian_based import JacobianBasedController
from cadet_ppl.baselines.online_gpr import OnlineGPRController
from cadet_ppl.config import CadetConfig

BASELINES = ("jacobian_based", "online_gpr", "gp_wrm", "fem_based")
DEFAULT_GAINS = {"jacobian_based": 0.5, "online_gpr": 0.5, "gp_wrm": 0.5, "fem_based": 0.5}

__all__ = [
    "BASELINES",
    "DEFAULT_GAINS",
    "BaselineController",
    "check_extra",
    "FEMBasedController",
    "GPActiveSet",
    "GPWRMController",
    "JacobianBasedController",
    "OnlineGPRController",
    "keep_in_workspace",
    "make_baseline",
    "nominal_target_jacobian",
    "saturate",
]


def check_extra(config: CadetConfig) -> float | None:
    """``config.extra["baseline_gain"]`` (None when absent), or ValueError naming the key.

    Checked up front by the suites (before any trial file is written) and by
    :func:`make_baseline`.
    """
    if "baseline_gain" not in config.extra:
        return None
    v = config.extra["baseline_gain"]
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (0 < float(v) < math.inf):
        raise ValueError(
            f"[controller.extra] baseline_gain = {v!r}: expected a finite number > 0 "
            "(the baselines' gain λ, e.g. baseline_gain = 0.5)"
        )
    return float(v)


def make_baseline(
    name: str,
    config: CadetConfig,
    *,
    plant: Any = None,
    n_g: int,
    n_p: int,
    m: int,
    p_desired: Any,
    u_max_mm: float | None = None,
    workspace_mm: float | None = None,
    seed: int = 0,
    gain: float | None = None,
) -> BaselineController:
    """A baseline controller by name, configured for the plant's dimensions.

    ``plant`` is read only by ``fem_based`` (for its nominal model: the
    scenario, the grasped nodes and the tracked features — never the trial's
    randomised parameters). ``gain`` overrides λ; ``config.extra`` may hold
    ``{"baseline_gain": λ}`` for the same purpose.
    """
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")
    lam = gain if gain is not None else check_extra(config)
    lam = DEFAULT_GAINS[name] if lam is None else lam
    kw = dict(
        n_g=n_g,
        n_p=n_p,
        m=m,
        p_desired=p_desired,
        u_max_mm=u_max_mm,
        workspace_mm=workspace_mm,
        seed=seed,
        gain=float(lam),
    )
    if name == "jacobian_based":
        return JacobianBasedController(config, **kw)
    if name == "online_gpr":
        return OnlineGPRController(config, **kw)
    if name == "gp_wrm":
        return GPWRMController(config, **kw)
    if plant is None:
        raise ValueError("fem_based: needs the plant (for its nominal model)")
    return FEMBasedController(config, nominal_jacobian=nominal_target_jacobian(plant), **kw)
