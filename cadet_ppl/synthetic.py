"""Synthetic trial logs sampled from the SCM with known λ_b, R_noise and switch times.

Used by the smoothing/calibration tests and the examples: the responses come
from :func:`cadet_ppl.scm.sample_observations` with the *true* constants and a
given mode schedule; the ``belief`` column is the online filter of §V-A
(:class:`cadet_ppl.belief.ModeBelief`, eq. bayes) run the way the controller
runs it — the first N_0 responses buffered, P_n fitted from them with the
filter's λ_b (:func:`cadet_ppl.proxy_response.fit_proxy_response`), replayed,
then one update per cycle. The filter's coupling is an idealised GP that knows
the true Jacobian (μ_J = J, var_J = 0.01); the controller's GP learns it. The
directory is written with :class:`cadet_ppl.trial_log.TrialRecorder`, so
:func:`cadet_ppl.trial_log.load_trial` reads it like a ``cadet run --out`` log.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from cadet_ppl.belief import ModeBelief
from cadet_ppl.likelihood import CompiledLikelihood
from cadet_ppl.proxy_response import fit_proxy_response
from cadet_ppl.scm import ScmParameters, sample_observations
from cadet_ppl.trial_log import KINDS, TrialRecorder

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SyntheticTrialSpec:
    """A synthetic trial: dimensions, true SCM constants, mode schedule, filter settings.

    Attributes:
        n_cycles: logged cycles N (N − 1 responses).
        schedule: ((first response index, mode), ...) sorted, starting at 0; the
            mode of response t is the last entry with index ≤ t.
        lambda_b: true blocked attenuation (the response under τ=2 is λ_b A_n u).
        target_noise_mm: true R_noise scale (R = σ² I, mm).
        proxy_noise_mm: true Σ_n scale (Σ_n = σ² I, mm).
        n_g, n_p, m: feature and action dimensions.
        n_initial: N_0 probe cycles at the start (opposite pairs ±d).
        probe_mm, task_mm: magnitudes of the initial probes and of later commands.
        coupling_scale: std of the true Jacobian's entries (mm/mm).
        filter_lambda_b, filter_noise_mm, filter_epsilon: the online filter's λ_b,
            R_noise scale and transition ε (the controller's config; paper: 0.4, 0.3, 0).
        seed: everything random flows from it.
    """

    n_cycles: int = 60
    schedule: tuple[tuple[int, int], ...] = ((0, 1), (30, 2))
    lambda_b: float = 0.3
    target_noise_mm: float = 0.3
    proxy_noise_mm: float = 0.2
    n_g: int = 4
    n_p: int = 2
    m: int = 2
    n_initial: int = 10
    probe_mm: float = 5.0
    task_mm: float = 2.0
    coupling_scale: float = 0.5
    filter_lambda_b: float = 0.4
    filter_noise_mm: float = 0.3
    filter_epsilon: float = 0.0
    seed: int = 0

    def modes(self) -> NDArray[np.int64]:
        """(N − 1,) the true mode of every response."""
        sched = sorted(self.schedule)
        if not sched or sched[0][0] != 0 or any(k not in (0, 1, 2) for _, k in sched):
            raise ValueError(
                f"schedule={self.schedule!r}: expected ((0, mode), ...) with modes in {{0, 1, 2}}"
            )
        tau = np.empty(self.n_cycles - 1, dtype=np.int64)
        for (start, k), nxt in zip(sched, [s for s, _ in sched[1:]] + [self.n_cycles]):
            tau[start:nxt] = k
        return tau


def _commands(spec: SyntheticTrialSpec, rng: np.random.Generator) -> tuple[Array, Array]:
    n = spec.n_cycles
    u = np.zeros((n, spec.m))
    kind = np.full(n, KINDS.index("task"))
    for t in range(n):
        if t < spec.n_initial:
            if t % 2 == 0:
                d = rng.normal(size=spec.m)
                d /= np.linalg.norm(d)
            u[t] = spec.probe_mm * d * (1 if t % 2 == 0 else -1)
            kind[t] = KINDS.index("probe")
        else:
            d = rng.normal(size=spec.m)
            u[t] = spec.task_mm * d / np.linalg.norm(d)
    return u, kind


def sample_trial(spec: SyntheticTrialSpec) -> tuple[dict[str, Array], dict[str, Any]]:
    """Sample a trial: (columns in the trial-log format, summary dict)."""
    if spec.n_cycles < spec.n_initial + 2:
        raise ValueError(f"n_cycles={spec.n_cycles}: need at least n_initial + 2")
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 0x5CA1]))
    tau = spec.modes()
    A = np.vstack([np.eye(spec.m)] * (spec.n_g // spec.m + 1))[: spec.n_g] * 0.8
    A = A + 0.15 * rng.normal(size=(spec.n_g, spec.m))
    J = spec.coupling_scale * rng.normal(size=(spec.n_p, spec.n_g))
    params = ScmParameters(
        torch.as_tensor(A),
        torch.eye(spec.n_g, dtype=torch.float64) * spec.proxy_noise_mm**2,
        spec.lambda_b,
        torch.eye(spec.n_p, dtype=torch.float64) * spec.target_noise_mm**2,
    )
    u, kind = _commands(spec, rng)
    obs = sample_observations(params, u[:-1], J, np.zeros_like(J), seed=rng, mode=tau)
    g = np.vstack([np.zeros(spec.n_g), np.cumsum(obs.dg, axis=0)]) + 50.0
    p = np.vstack([np.zeros(spec.n_p), np.cumsum(obs.dp, axis=0)]) + 80.0
    belief = _online_filter(spec, u, obs.dg, obs.dp, J)
    ent = -np.sum(belief * np.log(np.clip(belief, 1e-300, None)), axis=1)
    p_d = p[0] + 10.0
    true_mode = np.concatenate([[tau[0]], tau])
    cols = {
        "t": 0.1 * np.arange(spec.n_cycles),
        "g": g,
        "p": p,
        "u": u,
        "kind": kind,
        "belief": belief,
        "entropy": ent,
        "error": np.linalg.norm(p - p_d, axis=1),
        "backend": np.full(spec.n_cycles, -1),
        "score": np.full(spec.n_cycles, np.nan),
        "true_mode": true_mode,
        "engaged": true_mode == 2,
        "dtr": np.zeros(spec.n_cycles),
    }
    switches = [int(s) for s, _ in sorted(spec.schedule)[1:]]
    summary = {
        "scenario": "synthetic-scm",
        "seed": spec.seed,
        "controller": "synthetic",
        "true_mode": ("decoupled", "coupled", "blocked")[int(tau[-1])],
        "cycles": spec.n_cycles,
        "truth": {
            "lambda_b": spec.lambda_b,
            "target_noise_mm": spec.target_noise_mm,
            "switch_cycles": switches,
            "A_n": A.tolist(),
            "J": J.tolist(),
            "switch_rate": len(switches) / (spec.n_cycles - 2),
        },
        "spec": {k: v for k, v in asdict(spec).items()},
        "config": {
            "n_initial_probes": spec.n_initial,
            "lambda_b": spec.filter_lambda_b,
            "target_noise_mm": spec.filter_noise_mm,
            "transition_epsilon": spec.filter_epsilon,
        },
    }
    return cols, summary


def _online_filter(spec: SyntheticTrialSpec, u: Array, dg: Array, dp: Array, J: Array) -> Array:
    """The logged ``belief`` column: eq. (bayes) run as the controller runs it."""
    n0 = spec.n_initial
    belief = ModeBelief(None, transition_epsilon=spec.filter_epsilon)
    proxy = fit_proxy_response(u[:n0], dg[:n0], spec.filter_lambda_b)
    belief.set_likelihood(CompiledLikelihood(proxy, np.eye(spec.n_p) * spec.filter_noise_mm**2))
    var_J = np.full_like(J, 0.01)
    out = np.full((spec.n_cycles, 3), 1.0 / 3.0)
    for row in range(1, spec.n_cycles):
        t = row - 1  # response digested at this row
        if row == n0:
            for k in range(n0):
                belief.update(u[k], dg[k], dp[k], J, var_J)
        elif row > n0:
            belief.update(u[t], dg[t], dp[t], J, var_J)
        out[row] = belief.probs
    return out


def write_trial(out_dir: str | Path, spec: SyntheticTrialSpec) -> Path:
    """Sample a trial and write it as a trial directory (summary.json + cycles.npz)."""
    cols, summary = sample_trial(spec)
    rec = TrialRecorder()
    for i in range(spec.n_cycles):
        rec.append(**{k: v[i] for k, v in cols.items()}, status="")
    return rec.write(out_dir, summary)
