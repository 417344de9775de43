"""Sample synthetic trajectories from the SCM: a sticky mode chain driving Δg and Δp.

A generative Pyro program over whole trajectories: S trajectories in a
``pyro.plate``, ``pyro.markov`` over the cycles, the mode a Markov chain
(stay 1 − ε), and each cycle's response drawn by the SCM's per-step block
:func:`cadet_ppl.scm.observe_step` (Δg ~ N(λ_τ A_n u, Σ_n), Δp | Δg ~
N(𝟙[τ=1] J Δg, Σ_p,τ)). The proxy and target features are the running sums
of the responses. Printed: each trajectory's mode strip and, pooled, the
empirical switch rate (≈ ε), the blocked proxy attenuation |Δg|/|A_n u|
(≈ λ_b) and the mean target motion per mode. ``--out FILE.npz`` keeps the
samples. (For trial *logs* with a given switch schedule, see
:func:`cadet_ppl.synthetic.write_trial`.)

Run::

    python examples/04_sample_trajectories.py --n 4 --cycles 60 --switch-prob 0.05
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

LETTERS = "DCB"


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import pyro
    import pyro.distributions as dist
    import torch
    from pyro.ops.indexing import Vindex

    torch.set_num_threads(1)
    from cadet_ppl import scm
    from cadet_ppl.hmm import transition_matrix

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=4, help="trajectories")
    ap.add_argument("--cycles", type=int, default=60, help="cycles per trajectory")
    ap.add_argument("--switch-prob", type=float, default=0.05, help="ε")
    ap.add_argument("--lambda-b", type=float, default=0.4, help="true λ_b")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the samples to this .npz")
    ap.add_argument("--tiny", action="store_true", help="tiny budgets (tests)")
    args = ap.parse_args(argv)
    S, T = (2, 12) if args.tiny else (args.n, args.cycles)
    rng = np.random.default_rng(args.seed)
    n_g, n_p, m = 4, 2, 2
    A = np.vstack([np.eye(m), np.eye(m)]) * 0.8 + 0.1 * rng.normal(size=(n_g, m))
    J = 0.5 * rng.normal(size=(n_p, n_g))
    params = scm.ScmParameters(A, 0.04 * np.eye(n_g), args.lambda_b, 0.09 * np.eye(n_p))
    d = rng.normal(size=(S, T, m))
    u = torch.as_tensor(2.0 * d / np.linalg.norm(d, axis=-1, keepdims=True))
    mu_J, var_J = torch.as_tensor(J), torch.zeros(n_p, n_g, dtype=torch.float64)
    trans = transition_matrix(args.switch_prob)

    def trajectories() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        taus, dgs, dps = [], [], []
        with pyro.plate("trajectories", S, dim=-1):
            tau = None
            for t in pyro.markov(range(T)):
                probs = (
                    torch.full((3,), 1 / 3, dtype=torch.float64)
                    if tau is None
                    else Vindex(trans)[tau]
                )
                tau = pyro.sample(f"tau_{t}", dist.Categorical(probs))
                dg, dp = scm.observe_step(
                    params, u[:, t], tau, mu_J=mu_J, var_J=var_J, suffix=f"_{t}"
                )
                taus.append(tau)
                dgs.append(dg)
                dps.append(dp)
        return torch.stack(taus, 1), torch.stack(dgs, 1), torch.stack(dps, 1)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.seed)
        tau, dg, dp = (x.detach().numpy() for x in trajectories())
    g = np.cumsum(dg, axis=1)
    p = np.cumsum(dp, axis=1)
    for s in range(S):
        print(f"trajectory {s}: {''.join(LETTERS[k] for k in tau[s])}")
    switches = float(np.mean(tau[:, 1:] != tau[:, :-1]))
    print(f"switch rate {switches:.3f} (ε = {args.switch_prob})")
    nominal = np.einsum("ij,stj->sti", A, u.numpy())
    for k, name in enumerate(("decoupled", "coupled", "blocked")):
        sel = tau == k
        if not sel.any():
            continue
        ratio = (
            np.linalg.norm(dg[sel], axis=-1).mean() / np.linalg.norm(nominal[sel], axis=-1).mean()
        )
        print(
            f"  {name:<9} {int(sel.sum()):4d} cycles: |Δg|/|A_n u| = {ratio:.3f}, "
            f"mean |Δp| = {np.linalg.norm(dp[sel], axis=-1).mean():.3f} mm"
        )
    print(f"(blocked attenuation ≈ λ_b = {args.lambda_b}; the nominal modes ≈ 1 plus noise)")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, tau=tau, u=u.numpy(), dg=dg, dp=dp, g=g, p=p, A_n=A, J=J)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
