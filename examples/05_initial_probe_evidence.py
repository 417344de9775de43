"""How much Coupled-vs-not evidence do the N_0 initial probes hold? Pooled Bayes factors.

Algorithm 1 scores each response on its own: until Coupled-gated data reach
the GP, the Coupled likelihood of eq. L=1 draws J from the GP *prior* afresh
for every response, so evidence for one consistent, small J does not build
up across probes (measured on ``pancreas_weak``: a weak coupling loses to
Decoupled). This script asks what the same N_0 responses say when the
evidence is pooled, i.e. the marginal likelihood of the whole window under
one J, against Decoupled (Δp = noise):

* ``full J``: Δp_k = J Δg_k + ε, every element of J ~ N(0, s²) (the paper's
  J_adh with the GP's prior variance), rows independent;
* ``low rank``: Δp_k = B u_k + ε, B = J A (the grasper has m = 2 axes, so
  the window only ever sees J through B), elements ~ N(0, s²).

R_noise is estimated per trial from the opposite-pair sums, as
``target_noise_source = "initial_probes"`` does
(:func:`cadet_ppl.proxy_response.estimate_target_noise`), or fixed with
``--noise-mm``. ``--frame-correlation`` models the −½ correlation between
consecutive responses, which share a tracked frame (the controller's models,
eq. L=0 included, take responses as independent, except the pooled window with
``pooled_noise = "frame_differences"``). The probes are the
controller's own (``InitialProbes`` on the trial seed), the observations
sim2d's noisy tracked features. Printed per condition: the share of trials
whose log Bayes factor favours Coupled, and its median. Default seeds are
tuning seeds (≥ 10000): 11000 + i coupled, 12000 + i decoupled.
``--out FILE.npz`` keeps every log Bayes factor.

Run::

    python examples/05_initial_probe_evidence.py --scenario pancreas_weak --trials 12
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

MODELS = ("full J", "low rank")


def window(scenario: str, mode: str, seed: int, density: float | None, n0: int):
    """The N_0 initial probes of trial ``seed``: actions U, responses ΔG and ΔP (noisy)."""
    import sim2d
    from cadet_ppl.controller import InitialProbes, trial_rng

    kw = {} if density is None else {"adhesion_density": density}
    env = sim2d.make_env(scenario, mode=mode, seed=seed, **kw)
    obs, _ = env.reset(seed=seed)
    probes = InitialProbes(trial_rng(seed), env.action_dim, 5.0)
    g0, p0 = obs["proxy"].ravel(), obs["target"].ravel()
    U, DG, DP = [], [], []
    for _ in range(n0):
        u = probes.next()
        obs, *_ = env.step(u)
        g1, p1 = obs["proxy"].ravel(), obs["target"].ravel()
        U.append(u)
        DG.append(g1 - g0)
        DP.append(p1 - p0)
        g0, p0 = g1, p1
    return np.array(U), np.array(DG), np.array(DP)


def log_bayes_factors(
    U, DG, DP, noise_var: float, prior_var: float, frame_correlation: bool = False
) -> list[float]:
    """log p(ΔP | Coupled) − log p(ΔP | Decoupled) for each model in ``MODELS``.

    ``frame_correlation``: noise rows correlated −½ between consecutive responses
    Δp_k = p_{k+1} − p_k, which share a tracked frame (tridiagonal T); otherwise
    independent, as the controller's models (eq. L=0 included) take them by
    default.
    """
    from cadet_ppl.likelihood import frame_difference_rows, linear_response_log_evidence

    n = len(U)
    T = frame_difference_rows(np.full(n - 1, frame_correlation))
    R = noise_var * np.eye(DP.shape[1])
    d0 = linear_response_log_evidence(U, DP, R, 0.0, T)
    return [
        linear_response_log_evidence(DG, DP, R, prior_var, T) - d0,
        linear_response_log_evidence(U, DP, R, prior_var, T) - d0,
    ]


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from cadet_ppl.proxy_response import estimate_target_noise

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="pancreas_weak")
    ap.add_argument("--trials", type=int, default=12, help="trials per condition")
    ap.add_argument("--densities", type=float, nargs="+", default=[0.2, 0.6, 1.0])
    ap.add_argument("--prior-var", type=float, default=0.01, help="s² of each element")
    ap.add_argument(
        "--noise-mm", type=float, default=None, help="fixed R_noise std (default: estimated)"
    )
    ap.add_argument("--n0", type=int, default=10, help="N_0 initial probes")
    ap.add_argument(
        "--frame-correlation",
        action="store_true",
        help="model the -1/2 correlation of consecutive responses (shared frames)",
    )
    ap.add_argument("--out", default=None, help="write the log Bayes factors to this .npz")
    ap.add_argument("--tiny", action="store_true", help="tiny budgets (tests)")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.n0 < 4 or args.n0 % 2 or args.prior_var <= 0:
        print("--trials >= 1, an even --n0 >= 4 and --prior-var > 0 expected", file=sys.stderr)
        return 2
    n, densities = (1, args.densities[:1]) if args.tiny else (args.trials, args.densities)
    conditions = [("coupled", d) for d in densities] + [("decoupled", None)]
    out: dict[str, np.ndarray] = {}
    print(f"{args.scenario}: log Bayes factor Coupled vs Decoupled over the N_0 = {args.n0} probes")
    print(f"{'condition':<18} " + "  ".join(f"{m + ': favours C / median':>28}" for m in MODELS))
    for mode, density in conditions:
        rows = []
        for i in range(n):
            seed = (11000 if mode == "coupled" else 12000) + i
            U, DG, DP = window(args.scenario, mode, seed, density, args.n0)
            if args.noise_mm is None:
                var = float(estimate_target_noise(U, DP, 0.05)[0, 0])
            else:
                var = args.noise_mm**2
            rows.append(log_bayes_factors(U, DG, DP, var, args.prior_var, args.frame_correlation))
        r = np.array(rows)
        name = mode if density is None else f"{mode} d={density:g}"
        out[name] = r
        cells = [
            f"{100 * (r[:, j] > 0).mean():>18.0f} % / {np.median(r[:, j]):>6.1f}"
            for j in range(len(MODELS))
        ]
        print(f"{name:<18} " + "  ".join(cells))
    if args.out:
        path = Path(args.out)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **{k.replace(" ", "_").replace("=", ""): v for k, v in out.items()})
        os.replace(tmp, path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
