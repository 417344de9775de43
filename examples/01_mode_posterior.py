"""Posterior over the transmission mode for a logged trial: offline smoothing vs the online filter.

The trial's responses 𝒴_t = (Δg_t, Δp_t) to u_t are run through the SCM as a
sticky HMM (:mod:`cadet_ppl.hmm`): the smoothed posterior P(τ_t | all 𝒴) by
exact forward–backward, cross-checked against Pyro itself —
``TraceEnum_ELBO.compute_marginals`` on the ``pyro.markov`` model and joint
path draws from ``infer_discrete(temperature=1)``. It prints the per-cycle
filter and smoothed beliefs and how many cycles earlier smoothing identifies
each mode change (:mod:`cadet_ppl.smoothing`).

Run::

    python examples/01_mode_posterior.py                 # a synthetic log
    python examples/01_mode_posterior.py --trial DIR     # a `cadet run --out DIR` log
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile

import numpy as np

LETTERS = "DCB"  # decoupled, coupled, blocked


def _strip(probs: np.ndarray, valid: np.ndarray | None = None) -> str:
    m = np.argmax(np.nan_to_num(probs, nan=-1.0), axis=1)
    return "".join(
        LETTERS[k] if valid is None or v else "."
        for k, v in zip(m, valid if valid is not None else m)
    )


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from cadet_ppl import hmm
    from cadet_ppl.smoothing import format_report, smooth_trial
    from cadet_ppl.synthetic import SyntheticTrialSpec, write_trial

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trial", default=None, help="trial directory (default: a synthetic log)")
    ap.add_argument("--switch-prob", type=float, default=0.02, help="ε of the sticky HMM")
    ap.add_argument("--samples", type=int, default=100, help="infer_discrete path draws")
    ap.add_argument("--tiny", action="store_true", help="tiny budgets (tests)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        trial = args.trial
        if trial is None:
            spec = SyntheticTrialSpec(
                n_cycles=20 if args.tiny else 70,
                task_mm=1.0,
                schedule=((0, 1), (14, 2)) if args.tiny else ((0, 1), (25, 0), (45, 2)),
                seed=2,
            )
            trial = str(write_trial(tmp, spec))
        res = smooth_trial(trial, switch_prob=args.switch_prob)
        r = res.responses
        print("MAP mode per cycle (D decoupled, C coupled, B blocked, . no belief yet)")
        if r.true_mode is not None:
            print(f"  truth     {''.join(LETTERS[k] if k >= 0 else '?' for k in r.true_mode)}")
        print(f"  filter    {_strip(r.filter_belief, r.filter_valid)}")
        print(f"  HMM filt. {_strip(res.hmm_filtered)}")
        print(f"  smoothed  {_strip(res.smoothed)}")
        print(format_report(res))

        # Pyro cross-checks on (at most) the first 40 cycles: exact marginals, then samples
        cut = ("u", "dg", "dp", "valid", "kind", "filter_belief", "filter_valid")
        sub = dataclasses.replace(r, true_mode=None, **{k: getattr(r, k)[:40] for k in cut})
        args_hmm = (sub, res.lambda_b, res.noise_scale, res.switch_prob)
        exact = hmm.forward_backward(
            hmm.emission_log_likelihoods(*args_hmm[:3]), res.switch_prob
        ).smoothed
        pyro_marg = hmm.pyro_smoothed_marginals(*args_hmm)
        print(
            f"TraceEnum_ELBO.compute_marginals vs forward-backward: max |Δ| = "
            f"{np.abs(pyro_marg - exact).max():.2e} over {len(sub)} cycles"
        )
        n = 5 if args.tiny else args.samples
        paths = hmm.sample_mode_paths(*args_hmm, num_samples=n, seed=0)
        freq = np.stack([(paths == k).mean(0) for k in range(3)], axis=1)
        print(
            f"infer_discrete(temperature=1), {n} joint draws: max |freq − marginal| = "
            f"{np.abs(freq - exact).max():.3f} (Monte Carlo, ~1/sqrt({n}))"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
