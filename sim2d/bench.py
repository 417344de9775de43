"""``cadet bench sim``: control-cycle cost and settling of the sim2d plant.

Rows (shared format of :mod:`cadet_ppl.benchmarking`):

- ``sim/control_step`` per mode: wall time of one ``env.step`` (one control
  period of simulated time) with ``realtime_factor = control_period / p50``,
  and ``end_of_cycle_error``: the largest relative difference, over random
  3–5 mm probes, between the feature response measured at the end of the
  cycle and the settled response (30 more cycles at rest), disturbance off.
  Speed must not be bought with unsettled responses (target ≤ 0.02).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from cadet_ppl.benchmarking import (
    check_args,
    publish,
    result,
    time_calls,
)
from sim2d.env import make_env
from sim2d.scenario import load_scenario
from sim2d.trial import MODES

MAX_APPROACH_CYCLES = 200
"""Cycles of task motion after which a blocked bench trial that has not engaged its
obstacle is refused (the shipped scenes engage within about 10)."""
STILL = {
    "disturbance__respiration_amplitude_mm": 0.0,
    "disturbance__cardiac_amplitude_mm": 0.0,
    "noise_std_mm": 0.0,
}


def end_of_cycle_error(scenario: str, mode: str, n_probes: int = 10, seed: int = 0) -> dict:
    """Relative end-of-cycle vs settled error of the feature response (max and median)."""
    rng = np.random.default_rng(seed)
    errs = []
    for k in range(n_probes):
        env = make_env(scenario, mode=mode, seed=seed + k, **STILL)
        if mode == "blocked":  # engage the obstacle by task motion first, then push in
            d = env.setup.desired_grasp_offset_mm
            step = 5.0 * d / np.linalg.norm(d)
            info: dict = {"engaged": False}
            for _ in range(MAX_APPROACH_CYCLES):
                _, _, _, _, info = env.step(step)
                if info["engaged"]:
                    break
            else:
                raise ValueError(
                    f"the target of {scenario!r} (blocked, seed {seed + k}) never "
                    f"engaged its obstacle in {MAX_APPROACH_CYCLES} cycles of motion towards "
                    "p_d (check grasper.workspace_mm and obstacle.gap_mm)"
                )
            for _ in range(30):
                env.step(np.zeros(2))
            u = step * rng.uniform(0.6, 1.0)
        else:
            u = rng.normal(size=2)
            u *= rng.uniform(3.0, 5.0) / np.linalg.norm(u)
        x0 = _features(env)
        env.step(u)
        x1 = _features(env)
        for _ in range(30):
            env.step(np.zeros(2))
        x2 = _features(env)
        errs.append(float(np.linalg.norm(x1 - x2)) / max(float(np.linalg.norm(x2 - x0)), 1e-12))
    return {
        "end_of_cycle_error": float(np.max(errs)),
        "end_of_cycle_error_p50": float(np.median(errs)),
    }


def _features(env) -> np.ndarray:
    x = env.scene.positions
    return np.r_[x[env.setup.proxy_features].ravel(), x[env.setup.target_features].ravel()]


def bench_control_step(scenario: str, mode: str, samples: int) -> dict:
    """Time one control cycle (random bounded probes around the start)."""
    env = make_env(scenario, mode=mode, seed=0)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(samples + 100, 2))
    dirs *= (5.0 / np.linalg.norm(dirs, axis=1))[:, None]

    def one(i: int) -> None:
        env.step(dirs[i // 2] * (1 if i % 2 == 0 else -1))

    timing = time_calls(one, samples=samples, warmup=20)
    period = env.control_period_s
    params = {
        "scenario": scenario,
        "mode": mode,
        "substeps": env.setup.substeps,
        "period_s": period,
    }
    extra = end_of_cycle_error(scenario, mode)
    return result(
        "sim/control_step",
        params,
        timing,
        realtime_factor=period / (timing["p50_us"] * 1e-6),
        **extra,
    )


def main(argv: list[str]) -> int:
    """``cadet bench sim [--json PATH] [--scenario NAME] [--samples N]``."""
    ap = argparse.ArgumentParser(prog="cadet bench sim", description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write results here")
    ap.add_argument(
        "--scenario", default="pancreas", help="a packaged scene or a .toml path (default pancreas)"
    )
    ap.add_argument(
        "--samples", type=int, default=300, help="timed control cycles per mode, >= 1 (default 300)"
    )
    ap.add_argument(
        "--modes",
        default="coupled,decoupled,blocked",
        help="comma-separated transmission modes to time (default all three)",
    )
    args = ap.parse_args(argv)
    check_args(args.samples, args.json)
    modes = args.modes.split(",")
    if any(m not in MODES for m in modes) or len(set(modes)) != len(modes):
        raise ValueError(
            f"--modes {args.modes!r}: expected a comma-separated list of distinct modes "
            f"from {', '.join(MODES)}"
        )
    load_scenario(args.scenario)  # a bad scene is refused before any timing
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rows = [bench_control_step(args.scenario, m, args.samples) for m in modes]
    publish(rows, args.json)
    for r in rows:
        print(
            f"  {r['params']['mode']:<10} realtime_factor={r['realtime_factor']:.1f}  "
            f"end_of_cycle_error max={r['end_of_cycle_error']:.4f} "
            f"p50={r['end_of_cycle_error_p50']:.4f}"
        )
    return 0
