"""What every baseline controller shares: the cycle protocol, probes, settlement, bounds.

A baseline is a controller with the same interface as
:class:`~cadet_ppl.controller.CadetController` (``step(obs) -> Command``,
``settled``, ``probes``) and the same protocol, so that the comparison of
§VII-F isolates the *model and control law*:

* **Start alike.** The first N_0 cycles (``config.n_initial_probes``) are the
  same bounded exploratory moves CADeT makes (opposite pairs (d, −d) of
  magnitude ε_probe, d uniform on the sphere, drawn from the same seeded
  stream, so the moves are identical to CADeT's for the same trial seed). Each
  baseline initialises its model from these N_0 responses.
* **Settlement** (eq. settlement_condition): e_t ≤ ε_p and ‖u_t‖₂ ≤ ε_u for N_s
  consecutive cycles → hold for the rest of the trial.
* **Bounds.** A task command is saturated by scaling (direction kept) to the
  box |u|∞ ≤ u_max, then projected so the grasper stays inside the workspace
  box |offset + u|∞ ≤ workspace (CADeT's MPC has the same two constraints);
  a final clip, shared by task commands and the exploratory probes, guarantees
  both boxes whatever a subclass returns (a grasper already outside the
  workspace may only move back). As in CADeT, a cycle whose grasp offset is
  not finite (or ≥ 1e6 mm: lost) is held, since the offset decides which
  commands stay inside the workspace, and so are features ≥ 1e6 mm.
* **No mode inference.** The diagnostics report the belief as Coupled with
  certainty (b = [0, 1, 0], H = 0): every baseline implicitly assumes that the
  target follows the robot. The trial runner's rules (identification,
  quiescence early stop) therefore treat baselines exactly as they treat a
  CADeT controller whose belief has converged on Coupled (so no re-check
  probe is armed: ``recheck_armed`` is CADeT's only).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.config import CadetConfig, require_int
from cadet_ppl.controller import (
    KIND_HOLD,
    KIND_PROBE,
    KIND_TASK,
    MAX_FEATURE_MM,
    Command,
    InitialProbes,
    last_guard,
    observation_arrays,
    observation_time,
    task_workspace,
    trial_rng,
    validate_task,
)
from cadet_ppl.metrics import Settlement, shape_error
from cadet_ppl.plant import Observation

Array = NDArray[np.float64]
Sample = tuple[Array, Array, Array, Array, Array]
"""One response: (u, Δg, Δp, g before, p before)."""

COUPLED_CERTAIN = np.array([0.0, 1.0, 0.0])
PINV_RCOND = 1e-3
"""Relative cut-off of every pseudo-inverse in the baselines' control laws: a
singular direction below 1e-3·σ_max (no excitation) gets no command."""


def saturate(u: Array, u_max: float) -> Array:
    """Scale ``u`` so that |u|∞ ≤ u_max, keeping its direction."""
    u = np.asarray(u, dtype=float)
    peak = float(np.max(np.abs(u))) if u.size else 0.0
    return u * (u_max / peak) if peak > u_max else u


def keep_in_workspace(u: Array, offset: Array, workspace: float) -> Array:
    """The part of ``u`` that keeps |offset + u|∞ ≤ workspace (per-axis projection)."""
    offset = np.asarray(offset, dtype=float)
    return np.clip(offset + u, -workspace, workspace) - offset


def least_squares_jacobian(dR: Array, dS: Array, rcond: float = PINV_RCOND) -> Array:
    """Ĵ = ΔS ΔR⁺ from stacked rows: dR (N, n_r) motions, dS (N, n_s) responses → (n_s, n_r)."""
    return np.asarray(dS, float).T @ np.linalg.pinv(np.asarray(dR, float).T, rcond=rcond)


class BaselineController:
    """The shared cycle of every baseline; subclasses supply the model and control law.

    Subclasses implement :meth:`initialise` (from the N_0 exploratory samples),
    :meth:`observe` (one later response) and :meth:`control` (the raw task
    command before bounds).

    Args:
        config: CADeT's configuration; baselines read N_0, ε_probe, ε_p, ε_u,
            N_s, u_max and the workspace from it (the same limits for all).
        n_g, n_p, m: proxy-feature, target-feature and action dimensions.
        p_desired: (n_p,) desired target configuration p_d (mm).
        u_max_mm: the plant's command bound; min(config.u_max_mm, u_max_mm) is used.
        workspace_mm: the plant's workspace half-width; min(config.workspace_mm,
            workspace_mm) is used.
        seed: the trial seed (the exploratory moves are CADeT's for this seed).
    """

    name = "baseline"

    def __init__(
        self,
        config: CadetConfig,
        *,
        n_g: int,
        n_p: int,
        m: int,
        p_desired: Array,
        u_max_mm: float | None = None,
        workspace_mm: float | None = None,
        seed: int = 0,
    ) -> None:
        self.p_desired, self.u_max = validate_task(
            config, n_p=n_p, m=m, p_desired=p_desired, u_max_mm=u_max_mm, min_m=1
        )
        self.workspace = task_workspace(config, workspace_mm)
        self.config = config
        self.n_g, self.n_p, self.m = require_int("n_g", n_g, 1), int(n_p), int(m)
        # the same stream, so the same exploratory moves, as CadetController
        self.initial_probes = InitialProbes(trial_rng(seed), self.m, config.probe_magnitude_mm)
        self.settlement = Settlement.from_config(config)
        self.probes = 0  # no information-guided probes (only the N_0 shared ones)
        self.initialised = False
        self.cycle = 0
        self._last_time = -math.inf  # time_s of the last observation not stale
        self.samples: list[Sample] = []
        self._prev: Observation | None = None
        self._offset: Array | None = None  # this cycle's grasp offset (None: not usable)
        self._last_u = np.zeros(self.m)

    @property
    def settled(self) -> bool:
        """True once eq. (settlement_condition) held N_s cycles (then it holds)."""
        return self.settlement.settled

    # ------------------------------------------------------------- interface
    def initialise(self, samples: list[Sample]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def observe(self, sample: Sample) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def control(self, g: Array, p: Array, offset: Array) -> Array:  # pragma: no cover
        raise NotImplementedError

    def info(self) -> dict[str, Any]:
        """Extra diagnostics of the model (e.g. the active-set size)."""
        return {}

    # ------------------------------------------------------------------ step
    def step(self, obs: Observation) -> Command:
        """One control cycle: digest the last response, then choose u_t."""
        g, p, offset = observation_arrays(obs, self.n_g, self.n_p, self.m)
        t = observation_time(obs, self._last_time)
        self.cycle += 1
        if t is None:  # not newer than the last observation (see CadetController.step)
            self._prev, self._last_u = None, np.zeros(self.m)
            return self._emit(np.zeros(self.m), KIND_HOLD, p, "stale_observation")
        self._last_time = t
        self._offset = offset if np.all(np.abs(offset) < MAX_FEATURE_MM) else None
        if not (np.all(np.abs(g) < MAX_FEATURE_MM) and np.all(np.abs(p) < MAX_FEATURE_MM)):
            self._prev, self._last_u = None, np.zeros(self.m)
            return self._emit(np.zeros(self.m), KIND_HOLD, p, "skipped_nonfinite")
        if self._offset is None:
            # where the grasper is decides which commands keep it in the workspace
            self._prev, self._last_u = None, np.zeros(self.m)
            return self._emit(np.zeros(self.m), KIND_HOLD, p, "unknown_offset")
        if self._prev is not None:
            self._digest(
                (
                    self._last_u.copy(),
                    g - self._prev.proxy_features,
                    p - self._prev.target_features,
                    self._prev.proxy_features,
                    self._prev.target_features,
                )
            )
        self._prev = Observation(g.copy(), p.copy(), obs.time_s, offset.copy())
        if self.settled:
            cmd = self._emit(np.zeros(self.m), KIND_HOLD, p, "settled")
        elif not self.initialised:
            cmd = self._emit(self.initial_probes.next(), KIND_PROBE, p, "initial")
        else:
            cmd = self._task(g, p, offset)
        self._last_u = cmd.u.copy()
        return cmd

    def _digest(self, sample: Sample) -> None:
        if self.initialised:
            self.observe(sample)
            return
        self.samples.append(sample)
        if len(self.samples) >= self.config.n_initial_probes:
            self.initialise(list(self.samples))
            self.initialised = True

    def _task(self, g: Array, p: Array, offset: Array) -> Command:
        """Bounded task command and the settlement test (eq. settlement_condition)."""
        u = np.asarray(self.control(g, p, offset), dtype=float)
        if not np.all(np.isfinite(u)):
            return self._emit(np.zeros(self.m), KIND_HOLD, p, "nonfinite_command")
        u = keep_in_workspace(saturate(u, self.u_max), offset, self.workspace)
        if self.settlement.update(float(shape_error(p, self.p_desired)), u):
            return self._emit(np.zeros(self.m), KIND_HOLD, p, "settled")
        return self._emit(u, KIND_TASK, p, self.name)

    def _emit(self, u: Array, kind: str, p: Array, status: str) -> Command:
        """Clip to the limits (the last guard, as CadetController's) and attach diagnostics."""
        u, held = last_guard(u, self._offset, self.workspace, self.u_max)
        if held:
            kind, status = KIND_HOLD, "nonfinite_command"
        finite = bool(np.all(np.isfinite(p)))
        diag = {
            "belief": COUPLED_CERTAIN.copy(),
            "entropy": 0.0,
            "error": float(shape_error(p, self.p_desired)) if finite else math.nan,
            "backend": None,
            "status": status,
            "score": math.nan,
            "weight": math.nan,
            "phase": "initial" if not self.initialised else kind,
            "map_mode": 1,
            **self.info(),
        }
        return Command(u=u, kind=kind, diagnostics=diag)
