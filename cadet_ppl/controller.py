"""Algorithm 1 of the paper: causal-aware indirect manipulation.

:class:`CadetController` talks to any :class:`~cadet_ppl.plant.Plant` through
observations only (it never reads ground truth). One call to :meth:`step`
is one control cycle: it digests the response 𝒴_{t-1} = [Δg; Δp] to the last
command and returns the next :class:`Command`.

Per cycle (Algorithm 1):

1. initial phase (q_n = 0): buffer (u, 𝒴); after N_0 bounded probes fit P_n
   (A_n, Σ_n), build P_stiff with λ_b, replay the buffer through the belief and
   seed the GP with the buffered samples that pass the Coupled confidence gate;
2. otherwise the Bayes update (eq. bayes) from eqs. (L=0)–(L=2), the gate
   counter n_GP and, when n_GP ≥ N_GP, the GP update (eq. gp_posterior);
3. if H(b) > H_th: an information-guided probe (eq. eig_action,
   eq. sample_based_approx); else the belief-weighted MPC (eq. qp) with
   M_t = b_t(τ=1) μ_t(g_t) Ĵ_g,t, and the settlement counter
   (eq. settlement_condition) that ends the trial with a hold.

Departures from the paper are options (README, "Departures from the paper"):
some default to the paper (``transition_epsilon``, the sticky-HMM predict step;
the ``variant`` ablations of §VII-D/§VII-E), others to the departure, each
chosen on tuning seeds (the release test, re-check probes, near-passive
responses skipped, ...), and :meth:`CadetConfig.paper` restores the literal
Algorithm 1 wherever a field can express it. The MPC constraints
(``u_max_mm``, ``workspace_mm``) are always on: the paper's QP is
unconstrained. Guards that the paper does not discuss and that never change a
valid command: non-finite or non-physical (> 1 km) observations or grasp
offsets are skipped (the cycle holds), and every emitted command is clipped to
the box |u|∞ ≤ u_max and to the workspace — a command outside its limits is
never emitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadet_ppl.belief import ModeBelief
from cadet_ppl.config import CadetConfig, require_int
from cadet_ppl.jacobian_gp import AdhesionJacobianGP, CoupledGate
from cadet_ppl.likelihood import (
    CompiledLikelihood,
    CoupledResponseEvidence,
    frame_difference_rows,
    pooled_window_log_likelihoods,
)
from cadet_ppl.metrics import Settlement, mean_displacement, shape_error
from cadet_ppl.plant import MAX_FEATURE_MM, Observation
from cadet_ppl.probing import Prober
from cadet_ppl.proxy_jacobian import BroydenJacobian
from cadet_ppl.proxy_response import estimate_target_noise, fit_proxy_response

Array = NDArray[np.float64]
KIND_PROBE, KIND_TASK, KIND_HOLD = "probe", "task", "hold"
MAX_LOST_CYCLES = 3
"""After this many consecutive cycles with non-finite features the controller
reports ``lost_features`` in its diagnostics (it holds on every such cycle)."""


@dataclass(frozen=True)
class Command:
    """One cycle's output.

    Attributes:
        u: (m,) incremental grasper command (mm), always inside the box |u|∞ ≤ u_max.
        kind: "probe", "task" or "hold".
        diagnostics: belief, entropy, error, planner backend/status, probe score, phase.
    """

    u: Array
    kind: str
    diagnostics: dict[str, Any] = field(default_factory=dict)


def trial_rng(seed: int) -> np.random.Generator:
    """The controller-side random stream of a trial (distinct from the plant's)."""
    return np.random.default_rng(np.random.SeedSequence([require_int("seed", seed, 0), 0xCADE7]))


def validate_task(
    config: CadetConfig,
    *,
    n_p: int,
    m: int,
    p_desired: Array,
    u_max_mm: float | None,
    min_m: int = 2,
) -> tuple[Array, float]:
    """Check a task's p_d and command bound; returns (p_d, u_max = min(config, plant)).

    The workspace half-width is :func:`task_workspace`.
    """
    n_p = require_int("n_p", n_p, 1)
    m = require_int("m", m, 1)
    expected = (
        f"p_desired: expected a real array of shape ({n_p},) in mm, |p_d| < {MAX_FEATURE_MM:g}"
    )
    if np.iscomplexobj(p_desired):
        raise ValueError(f"{expected}, got complex values")
    try:
        p_desired = np.asarray(p_desired, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{expected}, got {type(p_desired).__name__}: {exc}") from None
    if p_desired.shape != (n_p,):
        raise ValueError(f"{expected}, got shape {p_desired.shape}")
    if not np.all(np.abs(p_desired) < MAX_FEATURE_MM):  # NaN fails too
        raise ValueError(f"{expected} (observations beyond it are skipped as non-physical)")
    if m < min_m:
        raise ValueError(f"m={m}: expected an action dimension >= {min_m}")
    if u_max_mm is not None and not (float(u_max_mm) > 0 and math.isfinite(float(u_max_mm))):
        raise ValueError(f"u_max_mm={u_max_mm!r}: expected a finite number > 0")
    umax = config.u_max_mm if u_max_mm is None else min(config.u_max_mm, float(u_max_mm))
    if config.n_initial_probes < 2 * m:
        raise ValueError(
            f"CadetConfig.n_initial_probes={config.n_initial_probes}: expected >= 2·m = {2 * m} "
            "(the initial probes come in opposite pairs and must span the m action directions)"
        )
    return p_desired, float(umax)


def task_workspace(config: CadetConfig, workspace_mm: float | None) -> float:
    """The workspace half-width the controller plans in: min(config, plant) (mm).

    ``workspace_mm`` is the plant's own box (sim2d's ``grasper.workspace_mm``);
    None when the plant states none. A plant box wider than the config's does
    not widen the controller's: raise ``CadetConfig.workspace_mm`` for that.
    """
    if workspace_mm is None:
        return float(config.workspace_mm)
    w = float(workspace_mm)
    if not (w > 0 and math.isfinite(w)):
        raise ValueError(f"workspace_mm={workspace_mm!r}: expected a finite number > 0")
    return min(float(config.workspace_mm), w)


class InitialProbes:
    """The N_0 bounded probes of the initial phase (Algorithm 1, line 4).

    Probes have magnitude ε_probe and come in opposite pairs (d, −d) with d
    uniform on the sphere, so the grasper returns to the grasp start after
    every pair and the N_0 actions span every direction (A_n is identifiable).
    The paper only asks for bounded probes; the pairing is our choice.
    """

    def __init__(self, rng: np.random.Generator, m: int, magnitude: float) -> None:
        self.rng, self.m, self.magnitude = rng, int(m), float(magnitude)
        self.count = 0
        self._dir: Array | None = None

    def next(self) -> Array:
        """The next probe (m,) in mm."""
        k = self.count
        self.count += 1
        if self._dir is None or k % 2 == 0:
            d = self.rng.normal(size=self.m)
            self._dir = d / np.linalg.norm(d)
            return self.magnitude * self._dir
        return -self.magnitude * self._dir


EXCITE_RATIO = 0.1
"""``excite_coupling``: an action direction whose gain is below this fraction of
the strongest one counts as not yet learnt."""
EFFORT_GAIN_FLOOR = 1e-4
"""Lower bound on σ_max(μ_t Ĵ_g)² in the scaled effort weight (a 1 % transmission):
keeps R > 0, the QP strictly convex, when no coupling has been learnt yet."""


def last_guard(
    u: ArrayLike, offset: Array | None, workspace: float, u_max: float
) -> tuple[Array, bool]:
    """(u clipped to the limits, whether it was replaced by a hold), for every controller.

    The limits: |u|∞ ≤ u_max, and the grasper stays in the workspace box
    |offset + u|∞ ≤ W (a grasper already outside it may only move back; an
    unknown ``offset`` skips that box). A non-finite u becomes the hold u = 0.
    """
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        return np.zeros(u.shape), True
    if offset is not None:
        u = np.clip(u, np.minimum(-workspace - offset, 0.0), np.maximum(workspace - offset, 0.0))
    return np.clip(u, -u_max, u_max), False


def observation_arrays(obs: Observation, n_g: int, n_p: int, m: int) -> tuple[Array, Array, Array]:
    """(g, p, grasp offset) of ``obs`` as float arrays; ``ValueError`` for complex
    values or shapes other than (n_g,), (n_p,), (m,). Shared by every controller."""
    arrays = []
    for name in ("proxy_features", "target_features", "grasp_offset_mm"):
        if not hasattr(obs, name):
            raise ValueError(
                f"observation: expected an Observation (proxy_features, target_features, "
                f"time_s, grasp_offset_mm), got {type(obs).__name__} without {name}"
            )
        value = getattr(obs, name)
        if np.iscomplexobj(value):
            raise ValueError(f"observation: {name} must be real (mm), got complex values")
        try:
            arrays.append(np.asarray(value, dtype=float))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"observation: {name} must be a real array (mm): {exc}") from None
    g, p, offset = arrays
    if g.shape != (n_g,) or p.shape != (n_p,):
        raise ValueError(
            f"observation: expected proxy ({n_g},) and target ({n_p},) features, "
            f"got {g.shape} and {p.shape}"
        )
    if offset.shape != (m,):
        raise ValueError(
            f"observation: expected grasp_offset_mm of shape ({m},), got {offset.shape}"
        )
    return g, p, offset


def observation_time(obs: Observation, last_time: float) -> float | None:
    """``obs.time_s`` as a float when it is later than ``last_time``, else None: the
    observation is stale (a frozen or replayed stream, or a non-finite time) and
    the cycle holds. Shared by every controller. ValueError unless a real number."""
    t = getattr(obs, "time_s", None)
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise ValueError(f"observation: time_s must be a real number (s), got {t!r}")
    t = float(t)
    return t if math.isfinite(t) and t > last_time else None


class CadetController:
    """The CADeT controller (Algorithm 1).

    Args:
        config: the parameters (paper defaults).
        n_g, n_p, m: proxy-feature, target-feature and action dimensions.
        p_desired: (n_p,) desired target configuration p_d (mm).
        u_max_mm: the plant's per-cycle command bound; the controller uses
            min(config.u_max_mm, u_max_mm).
        workspace_mm: the plant's workspace half-width around the grasp start;
            the controller uses min(config.workspace_mm, workspace_mm).
        seed: the trial seed; all of the controller's randomness flows from it.
    """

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
        planner: Any | None = None,
    ) -> None:
        self.p_desired, self.u_max = validate_task(
            config, n_p=n_p, m=m, p_desired=p_desired, u_max_mm=u_max_mm
        )
        self.workspace = task_workspace(config, workspace_mm)
        self.config = config
        self.n_g, self.n_p, self.m = require_int("n_g", n_g, 1), int(n_p), int(m)
        self.rng = trial_rng(seed)
        self._planner = planner
        self.R = np.eye(self.n_p) * config.target_noise_mm**2
        self.belief = ModeBelief(
            None,
            backend=config.belief_backend,
            transition_epsilon=config.transition_epsilon,
            prob_floor=config.belief_prob_floor,
        )
        self.gp = AdhesionJacobianGP(
            self.n_g,
            self.n_p,
            window=config.jacobian_window,
            min_pairs=config.jacobian_min_pairs,
            outputscale=config.gp_outputscale,
            max_train=config.gp_max_points or None,
            pinv_rcond=config.pinv_rcond,
            pinv_atol=config.pinv_atol_mm,
        )
        self.gate = CoupledGate(config.gp_gate_belief, config.gp_gate_count)
        self.gate_updates = 0  # confidence-gate updates so far (responses judged for the GP)
        self.buffer: list[tuple[Array, Array, Array, Array]] = []  # (u, Δg, Δp, g_prev)
        self._buffer_frames: list[int] = []  # the cycle of each buffered response's first frame
        self.likelihood: CompiledLikelihood | None = None
        self.prober: Prober | None = None
        self.proxy_jacobian: BroydenJacobian | None = None
        self.adhesion_jacobian: BroydenJacobian | None = None  # jacobian_coupling variant
        self.q_n = 0
        self.fit_failures: list[str] = []
        self.settlement = Settlement.from_config(config)
        self.initial_probes = InitialProbes(self.rng, self.m, config.probe_magnitude_mm)
        self.n_lost = 0
        self.cycle = 0
        self.probes = 0  # mode probes (H(b) > H_th) after the N_0 initial ones
        self.excitations = 0  # coupling-excitation probes (excite_coupling)
        self.release_resets = 0  # belief reopenings by the release test (release_motion_mm)
        self.rechecks = 0  # re-check probe pairs (recheck_cycles), not in ``probes``
        self._recheck_return: Array | None = None  # second half of a re-check pair
        self._coupled_seen = False  # the belief was confidently Coupled in this trial
        self._still_cycles = 0  # consecutive task cycles with ‖u‖ ≤ ε_u
        self._last_time = -math.inf  # time_s of the last observation not stale
        self.n_stale = 0  # cycles held because the observation was not newer
        self._recheck_round = 0  # re-checks since the belief was last confidently Coupled
        self._prev: Observation | None = None
        self._prev_cycle = 0  # the cycle whose observation is self._prev
        self._last_u = np.zeros(self.m)
        self._excite_pending: Array | None = None  # second half of an excitation pair
        self._e_t = math.nan  # shape error of this cycle's observation (set once in step)
        self._offset: Array | None = None  # this cycle's grasp offset (None: not usable)
        self.coupled_evidence: CoupledResponseEvidence | None = None
        self._no_coupling = np.zeros((self.n_p, self.n_g))  # J = 0 for the sequential factor

    @property
    def settled(self) -> bool:
        """True once eq. (settlement_condition) held N_s cycles (the trial then holds)."""
        return self.settlement.settled

    # ------------------------------------------------------------------ planner
    @property
    def planner(self) -> Any:
        if self._planner is None:
            from ocp import make_planner

            budget = self.config.planner_time_budget_s
            self._planner = make_planner(
                self.config.planner,
                n_p=self.n_p,
                m=self.m,
                horizon=self.config.horizon,
                time_budget_s=budget if budget > 0 else None,
            )
        return self._planner

    # --------------------------------------------------------------------- step
    def step(self, obs: Observation) -> Command:
        """One control cycle: digest 𝒴_{t−1}, then choose u_t (Algorithm 1)."""
        g, p, offset = observation_arrays(obs, self.n_g, self.n_p, self.m)
        t = observation_time(obs, self._last_time)
        self.cycle += 1
        if t is None:
            # not newer than the last observation: commands may have gone unanswered
            # (a frozen stream would otherwise be answered at full rate, open loop)
            self.n_stale += 1
            self._prev = None
            self._last_u = np.zeros(self.m)
            return self._emit(np.zeros(self.m), KIND_HOLD, p, status="stale_observation")
        self._last_time = t
        self._offset = offset if np.all(np.abs(offset) < MAX_FEATURE_MM) else None
        if not (np.all(np.abs(g) < MAX_FEATURE_MM) and np.all(np.abs(p) < MAX_FEATURE_MM)):
            finite = np.all(np.isfinite(p))
            self._e_t = float(shape_error(p, self.p_desired)) if finite else math.nan
            self.n_lost += 1
            self._prev = None  # the next response is not attributable to one command
            self._last_u = np.zeros(self.m)
            return self._emit(
                np.zeros(self.m),
                KIND_HOLD,
                p,
                status="lost_features" if self.n_lost >= MAX_LOST_CYCLES else "skipped_nonfinite",
            )
        if self._offset is None:
            # where the grasper is decides which commands keep it in the workspace
            self._e_t = float(shape_error(p, self.p_desired))
            self._prev = None
            self._last_u = np.zeros(self.m)
            return self._emit(np.zeros(self.m), KIND_HOLD, p, status="unknown_offset")
        self.n_lost = 0
        self._e_t = float(shape_error(p, self.p_desired))
        if self._prev is not None:
            u_resp = self._response_action(offset)
            if u_resp is not None:
                self._digest(
                    u_resp,
                    g - self._prev.proxy_features,
                    p - self._prev.target_features,
                    self._prev.proxy_features,
                )
        self._prev = Observation(g.copy(), p.copy(), obs.time_s, offset.copy())
        self._prev_cycle = self.cycle
        if self.q_n > 0 and self.belief.map_mode() == 1:
            if self.belief.entropy() <= self.config.entropy_threshold:
                self._coupled_seen, self._recheck_round = True, 0
        if self.settled:
            cmd = self._emit(np.zeros(self.m), KIND_HOLD, p, status="settled")
        elif self.q_n == 0:
            cmd = self._emit(self.initial_probes.next(), KIND_PROBE, p, status="initial")
        elif self._recheck_return is not None:
            cmd = self._probe_back(p)
        elif self.belief.entropy() > self.config.entropy_threshold and self.config.policy != "none":
            cmd = self._probe(g, p, offset)
        elif self._recheck_due():
            self.rechecks += 1
            self._recheck_round += 1
            cmd = self._probe(g, p, offset, recheck=True)
            self._recheck_return = -cmd.u
        else:
            M0 = self._control_jacobian(g)
            excite = self.config.excite_coupling and self.config.policy != "none"
            v = self._excitation_direction(M0) if excite else None
            if v is None:
                cmd = self._task(M0, p, offset)
            else:
                cmd = self._excite(v, p, offset)
        self._last_u = cmd.u.copy()
        still = cmd.kind == KIND_TASK and np.linalg.norm(cmd.u) <= self.config.settle_command_mm
        self._still_cycles = self._still_cycles + 1 if still else 0
        return cmd

    # ------------------------------------------------------------ observation
    def _response_action(self, offset: Array) -> Array | None:
        """The action the response 𝒴_{t−1} answers (u in eqs. L=0–L=2).

        ``response_action = "commanded"`` is the paper's literal u_{t−1}.
        ``"applied"`` (default) uses the measured change of the grasper offset,
        which equals u_{t−1} whenever the plant executes it and otherwise keeps
        a clipped or refused command (a workspace limit, a robot hold) from
        reading as an attenuated, i.e. Blocked, response. A command the plant
        refused outright (offset unchanged) carries no information: the cycle
        is not digested.
        """
        if self.config.response_action == "commanded" or self._prev is None:
            return self._last_u
        applied = offset - self._prev.grasp_offset_mm  # both checked finite by step
        if np.linalg.norm(applied) < 1e-9 < np.linalg.norm(self._last_u):
            return None
        return applied

    def _digest(self, u: Array, dg: Array, dp: Array, g_prev: Array) -> None:
        """Bayes update, gate and GP update from one response (Algorithm 1, lines 13–21)."""
        if self.proxy_jacobian is not None:
            self.proxy_jacobian.update(u, dg)
        if self.q_n == 0:
            self.buffer.append((u.copy(), dg.copy(), dp.copy(), g_prev.copy()))
            self._buffer_frames.append(self._prev_cycle)
            if len(self.buffer) >= self.config.n_initial_probes:
                self._initialise_from_buffer()
            return
        if self._released(u, dp):
            # the response belongs to no mode the belief holds: it reopens the
            # belief and feeds neither it nor the gate and the GP
            self.belief.reset()
            self.release_resets += 1
            return
        mu_J, var_J = self._coupling(g_prev)
        if float(np.linalg.norm(u)) >= self.config.belief_min_action_mm:
            self._bayes(u, dg, dp, mu_J, var_J)
        elif self._e_t > self.config.settle_error_mm:
            # a near-passive response carries no evidence, but time passes: while
            # the robot is stalled away from p_d the sticky-HMM predict step still
            # applies (a no-op for ε = 0), so that the belief reopens and a probe
            # can find a released obstacle. At the goal it does not: there the
            # belief would reopen every few cycles and the probes would keep
            # breaking the settlement window.
            self.belief.predict()
        self._admit(self.belief.probs[1], g_prev, dg, dp)

    def _released(self, u: Array, dp: Array) -> bool:
        """The release test (``release_motion_mm``; a departure, 0 = off).

        True when the belief is confident (H(b) ≤ H_th) in Decoupled or Blocked
        (MAP), the trial has not settled, the robot stood still (‖u‖ ≤ ε_u),
        and the target still moved by more than ``release_motion_mm`` (mean
        feature displacement, the numerator of α_t). In both modes nothing the
        robot does moves the target (eqs. L=0, L=2: Δp ~ N(0, R) whatever u),
        and here the robot did nothing: the mode
        the belief holds no longer explains the target (an obstacle released).
        Inside ε_p too: a target that sprang back near p_d is re-identified and
        the MPC finishes the task.
        """
        c = self.config
        if c.release_motion_mm <= 0 or self.belief.map_mode() == 1:
            return False
        if self.settled or self.belief.entropy() > c.entropy_threshold:
            return False  # settled: the trial holds; open: Algorithm 1 probes (policy permitting)
        if float(np.linalg.norm(u)) > c.settle_command_mm:
            return False
        return float(mean_displacement(dp)) > c.release_motion_mm

    @property
    def recheck_armed(self) -> bool:
        """A re-check probe will come if the robot keeps standing still.

        Armed once the belief has been confidently Coupled in this trial, while
        the belief's MAP is Decoupled and the target is outside ε_p: the MPC
        has stopped because nothing moves the target, which after a lost
        transmission may no longer be true. Not under a Blocked MAP: there the
        proxy presses a stopped target, a probe loads the obstacle, and the
        release test watches for the target springing back. (A quiescent
        trial is not over while this holds: ``run_trial``'s early stop asks.)
        """
        c = self.config
        if c.recheck_cycles <= 0 or not self._coupled_seen or c.policy == "none":
            return False
        return self.belief.map_mode() == 0 and self._e_t > c.settle_error_mm

    @property
    def cycles_to_recheck(self) -> int | None:
        """Still cycles until the armed re-check fires (0: on the next cycle); None unarmed.

        Counted from the next call of :meth:`step`, assuming the robot keeps
        standing still (a moving robot restarts the count). The runner's early
        stop uses it: a re-check that cannot come before the cycle limit does
        not keep a quiescent trial going.
        """
        if not self.recheck_armed:
            return None
        due = self.config.recheck_cycles << self._recheck_round
        return max(0, due - self._still_cycles)

    def _recheck_due(self) -> bool:
        """The re-check probe (``recheck_cycles``; a departure, 0 = off) is due.

        While :attr:`recheck_armed` (and the belief is confident: otherwise
        Algorithm 1 is probing already), after ``recheck_cycles`` · 2^k still
        task cycles (‖u‖ ≤ ε_u), k the re-checks since the belief was last
        confidently Coupled: a transmission that stays lost is re-checked
        ever more rarely (about log₂ of the time it has been lost).
        """
        return self.cycles_to_recheck == 0

    def _bayes(self, u: Array, dg: Array, dp: Array, mu_J: Array, var_J: Array) -> None:
        """One belief update (eq. bayes); ``coupled_evidence`` picks the Coupled target factor."""
        ev = self.coupled_evidence
        if ev is None:
            self.belief.update(u, dg, dp, mu_J, var_J)
            return
        assert self.likelihood is not None
        zero = self._no_coupling
        ll = self.likelihood.log_likelihoods(u, dg, dp, zero, zero)  # [D, D, B]: J = 0
        ll[1] += ev.log_predictive(u, dp) - self.likelihood.target_null(dp)
        self.belief.update_log_likelihoods(ll)
        ev.update(u, dp)

    def _admit(self, b1: float, g_prev: Array, dg: Array, dp: Array) -> None:
        """Confidence-gated coupling update (§IV-B); ablations bypass the gate.

        The first ``config.mislabel_first_gate_updates`` updates (a fault
        injection of the §VII-D experiment, 0 in use) read b1 = 1.
        """
        self.gate_updates += 1
        if self.gate_updates <= self.config.mislabel_first_gate_updates:
            b1 = 1.0
        gated = self.gate.update(float(b1))
        variant = self.config.variant
        if variant in ("no_mode_conditioning", "direct_gp_update"):
            gated = True
        if not gated:
            return
        if variant == "jacobian_coupling":
            assert self.adhesion_jacobian is not None
            self.adhesion_jacobian.update(dg, dp)
        # The GP is fed in every variant: in ``jacobian_coupling`` only its
        # posterior variance is used (it depends on the training inputs alone),
        # so that ablation swaps the coupling mean and nothing else.
        self.gp.add_pair(g_prev, dg, dp)

    def _initialise_from_buffer(self) -> None:
        """Fit P_n, build P_stiff, replay the buffer, seed the GP (Algorithm 1, lines 16–18)."""
        us = np.array([b[0] for b in self.buffer])
        dgs = np.array([b[1] for b in self.buffer])
        try:
            c = self.config
            proxy = fit_proxy_response(
                us,
                dgs,
                c.lambda_b,
                shrinkage=None if c.sigma_n_shrinkage == "ledoit_wolf" else 0.0,
                variance_floor=c.sigma_n_floor_mm2,
                unbiased=c.sigma_n_unbiased,
            )
        except ValueError as exc:
            # Not in the paper: an unusable buffer (e.g. a feature jump) is
            # discarded and the initial probing phase starts again.
            self.buffer.clear()
            self._buffer_frames.clear()
            self.fit_failures.append(str(exc))
            return
        if self.config.target_noise_source == "initial_probes":
            dps = np.array([b[2] for b in self.buffer])
            self.R = estimate_target_noise(us, dps, self.config.target_noise_floor_mm)
        self.likelihood = CompiledLikelihood(proxy, self.R, self.config.eiv_noise_mm**2)
        self.belief.set_likelihood(self.likelihood)
        self.prober = Prober(
            self.likelihood,
            n_candidates=self.config.n_candidates,
            magnitude=self.config.probe_magnitude_mm,
            policy="eig" if self.config.policy == "none" else self.config.policy,
            rng=self.rng,
            random_set=self.config.random_probes,
        )
        self.proxy_jacobian = BroydenJacobian(
            proxy.A_n,
            alpha=self.config.broyden_alpha,
            min_step=self.config.broyden_min_step_mm,
        )
        if self.config.variant == "jacobian_coupling":
            self.adhesion_jacobian = BroydenJacobian(
                np.zeros((self.n_p, self.n_g)),
                alpha=self.config.broyden_alpha,
                min_step=self.config.broyden_min_step_mm,
            )
        self.coupled_evidence = (
            CoupledResponseEvidence(self.m, self.R, self.config.gp_outputscale)
            if self.config.coupled_evidence == "sequential"
            else None
        )
        if self.config.initial_evidence == "pooled":
            dps = np.array([b[2] for b in self.buffer])
            rows = None
            if self.config.pooled_noise == "frame_differences":
                frames = np.asarray(self._buffer_frames)
                rows = frame_difference_rows(np.diff(frames) == 1)
            self.belief.update_log_likelihoods(
                pooled_window_log_likelihoods(
                    self.likelihood, us, dgs, dps, self.config.gp_outputscale, rows
                )
            )
            for u, dg, dp, g_prev in self.buffer:
                if self.coupled_evidence is not None:
                    self.coupled_evidence.update(u, dp)
                self._admit(self.belief.probs[1], g_prev, dg, dp)
        else:
            for u, dg, dp, g_prev in self.buffer:
                mu_J, var_J = self._coupling(g_prev)
                self._bayes(u, dg, dp, mu_J, var_J)
                self._admit(self.belief.probs[1], g_prev, dg, dp)
        self.buffer.clear()
        self._buffer_frames.clear()
        self.q_n = 1

    def _coupling(self, g: Array) -> tuple[Array, Array]:
        """μ_t(g) and its element variances; the recursive estimate in the ablation."""
        mu_J, var_J = self.gp.predict(g)
        if self.adhesion_jacobian is not None:
            # jacobian_coupling ablation: the recursive estimate replaces the GP
            # mean; the GP's variance keeps eq. (L=1) as in the full controller.
            return self.adhesion_jacobian.J.copy(), var_J
        return mu_J, var_J

    # ---------------------------------------------------------------- actions
    def _control_jacobian(self, g: Array) -> Array:
        """μ_t(g_t) Ĵ_g,t: the unweighted local control Jacobian of eq. (qp)."""
        mu_J, _ = self._coupling(g)
        assert self.proxy_jacobian is not None
        return mu_J @ self.proxy_jacobian.J

    def _task_jacobian(self, M0: Array) -> tuple[Array, float]:
        """M_t = w_t μ_t(g_t) Ĵ_g,t (eq. qp) from ``M0`` = μ_t Ĵ_g, and the weight w_t used.

        w_t = b_t(τ=1) (the paper); 1 for ``no_mode_conditioning``;
        𝟙[argmax b = 1] for ``hard_mode_mpc``.
        """
        variant = self.config.variant
        if variant == "no_mode_conditioning":
            w = 1.0
        elif variant == "hard_mode_mpc":
            w = 1.0 if self.belief.map_mode() == 1 else 0.0
        else:
            w = float(self.belief.probs[1])
        return w * M0, w

    def _excitation_direction(self, M0: Array) -> Array | None:
        """The unit action direction the coupling model cannot yet predict, or None.

        ``excite_coupling`` (a departure; off = Algorithm 1): when the belief is
        confidently Coupled (b1 > β_GP), the target is still outside ε_p, and
        the unweighted control Jacobian μ_t Ĵ_g has an estimate but no usable
        gain along some action direction (σ_min < ``EXCITE_RATIO`` σ_max), the
        MPC cannot move the target that way and nothing in Algorithm 1 makes the
        robot try: the GP window only ever sees the directions it already knows
        (measured: GP-contamination trials whose only admitted probes were one
        (d, −d) pair stalled at 20 mm). The returned direction (the weakest
        right-singular vector) is probed with ε_probe, in (v, −v) pairs, so that
        the window learns it. While no estimate exists yet (the window is still
        filling) nothing is done, as in Algorithm 1.
        """
        if self._excite_pending is not None:
            return self._excite_pending
        if self.belief.probs[1] <= self.config.gp_gate_belief:
            return None
        if self._e_t <= self.config.settle_error_mm:
            return None
        if M0.size == 0 or not np.all(np.isfinite(M0)):
            return None
        _, sv, Vt = np.linalg.svd(M0)
        if sv[0] <= 1e-9:
            return None  # no estimate yet: the GP window is still filling
        if sv.size >= self.m and sv[-1] >= EXCITE_RATIO * sv[0]:
            return None
        return Vt[-1]

    def _excite(self, v: Array, p: Array, offset: Array) -> Command:
        """Probe the unlearnt direction ``v`` (:meth:`_excitation_direction`) as a (v, −v) pair."""
        if self._excite_pending is None:
            u = self.config.probe_magnitude_mm * v
            if np.any(np.abs(np.asarray(offset) + u) > self.workspace):
                u = -u
            self._excite_pending = -u / self.config.probe_magnitude_mm
        else:
            u = self.config.probe_magnitude_mm * v
            self._excite_pending = None
        self._probe_cycle()
        self.excitations += 1
        return self._emit(u, KIND_PROBE, p, status="excite")

    def _effort_weight(self, M0: Array) -> float:
        """r of R = r I in eq. (qp): ``control_weight``, or scaled by the plant's gain.

        ``control_weight_scale = "jacobian"`` (default): r = control_weight ·
        max(σ_max(M0)², 1e-4) with M0 = μ_t Ĵ_g the unweighted control
        Jacobian, so the MPC's feedback gain in target space does not depend on
        how strongly this tissue transmits (a weak coupling no longer makes the
        MPC deadbeat, nor a strong one timid), while b_t(τ=1) still attenuates the
        command as the paper intends. ``"absolute"``: r = control_weight.
        """
        r = float(self.config.control_weight)
        if self.config.control_weight_scale == "absolute":
            return r
        gain2 = float(np.linalg.norm(M0, 2) ** 2) if M0.size and np.all(np.isfinite(M0)) else 0.0
        return r * max(gain2, EFFORT_GAIN_FLOOR)

    def _probe_cycle(self) -> None:
        """Every probe cycle: it restarts n_s unless ``probe_resets_settlement`` is off."""
        if self.config.probe_resets_settlement:
            self.settlement.reset()

    def _probe(self, g: Array, p: Array, offset: Array, *, recheck: bool = False) -> Command:
        """Information-guided probe ⟂ the task direction (eq. eig_action).

        ``recheck``: the first half of a re-check pair (counted in ``rechecks``,
        not in the mode ``probes``).
        """
        assert self.prober is not None
        M, _ = self._task_jacobian(self._control_jacobian(g))
        grad = M.T @ (self.p_desired - p)
        task_dir = grad if np.linalg.norm(grad) > 1e-9 else None
        mu_J, var_J = self._coupling(g)
        choice = self.prober.select(self.belief.probs, mu_J, var_J, task_dir)
        u = np.asarray(choice.u, dtype=float)
        # a probe that would leave the workspace is mirrored (same information
        # under the linear response model, opposite displacement)
        if np.any(np.abs(np.asarray(offset) + u) > self.workspace):
            u = -u
        self._probe_cycle()
        if not recheck:
            self.probes += 1
        status = "recheck" if recheck else self.config.policy
        return self._emit(u, KIND_PROBE, p, status=status, score=choice.score)

    def _probe_back(self, p: Array) -> Command:
        """The second half of a re-check pair: back by the first half's δu."""
        assert self._recheck_return is not None
        u, self._recheck_return = self._recheck_return, None
        self._probe_cycle()
        return self._emit(u, KIND_PROBE, p, status="recheck")

    def _task(self, M0: Array, p: Array, offset: Array) -> Command:
        """Belief-weighted MPC (eq. qp) and the settlement test (eq. settlement_condition)."""
        from ocp import MPCProblem

        M, w = self._task_jacobian(M0)
        problem = MPCProblem(
            p_t=p,
            p_d=self.p_desired,
            M=M,
            offset=np.asarray(offset, dtype=float),
            q_weight=1.0,
            r_weight=self._effort_weight(M0),
            u_max=self.u_max,
            workspace=self.workspace,
        )
        res = self.planner.solve(problem)
        u = np.asarray(res.u0, dtype=float)
        if self.settlement.update(self._e_t, u):
            return self._emit(np.zeros(self.m), KIND_HOLD, p, status="settled", backend=res.backend)
        return self._emit(u, KIND_TASK, p, status=str(res.status), backend=res.backend, weight=w)

    def _emit(
        self,
        u: Array,
        kind: str,
        p: Array,
        *,
        status: str = "",
        backend: str | None = None,
        score: float = math.nan,
        weight: float = math.nan,
    ) -> Command:
        """Clip to the limits (the last guard) and attach diagnostics.

        The limits: |u|∞ ≤ u_max, and the grasper stays in the workspace box
        |offset + u|∞ ≤ W (a grasper already outside it may only move back).
        """
        u, held = last_guard(u, self._offset, self.workspace, self.u_max)
        if held:
            kind, status = KIND_HOLD, "nonfinite_command"
        probs = self.belief.probs
        diag = {
            "belief": probs.copy(),
            "entropy": float(self.belief.entropy()),
            "error": self._e_t,
            "backend": backend,
            "status": status,
            "score": float(score),
            "weight": float(weight),
            "phase": "initial" if self.q_n == 0 else kind,
            "map_mode": int(np.argmax(probs)),
        }
        return Command(u=u, kind=kind, diagnostics=diag)
