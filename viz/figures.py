"""The paper's figures (§VII) from plain arrays and dicts, written as PNG and PDF.

Every function takes data, an ``out_base`` path without suffix (parent
directories are created) and writes ``out_base.png`` and ``out_base.pdf``,
returning both paths. No pyplot: each figure is a standalone
``matplotlib.figure.Figure`` on the Agg canvas, so nothing depends on the
process's matplotlib backend and nothing global is touched.

Conventions: time in seconds, errors in mm, entropy in nat, beliefs as
(N, 3) rows over (decoupled, coupled, blocked); the paper's colours (mode 0
red, mode 1 orange, mode 2 blue).

=================================  ==========================================
function                           paper figure
=================================  ==========================================
:func:`plot_belief_error`          belief stacked area + shape error (exp. figs)
:func:`plot_entropy_modes`         fig:entropy (CADeT vs no additional probing)
:func:`plot_confusion`             fig:confusion_matrix
:func:`plot_simplex_trajectories`  fig:trajectories (2-simplex)
:func:`plot_dtr`                   fig:dtr (DTR vs time per method)
:func:`plot_gp_contamination`      fig:gp_contamination
:func:`plot_lambda_sensitivity`    tab:lambda_sensitivity (+ ``.tex`` table)
=================================  ==========================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from cadet_ppl.atomic import atomic_output, write_text_atomic

from .simplex import MODE_COLORS, MODE_NAMES, VERTICES, simplex_xy

MODE_LABELS = ("Decoupled", "Coupled", "Blocked")
METHOD_COLORS = {
    "CADeT": "#d62728",
    "GP-WRM": "#f28e2b",
    "Online GPR": "#1f77b4",
    "Jacobian": "#0000cd",
    "FEM": "#e377c2",
    "Gated": "#d62728",
    "Clean": "#1f77b4",
    "Direct update": "#f28e2b",
}
_CYCLE = ("#d62728", "#f28e2b", "#1f77b4", "#2ca02c", "#9467bd", "#e377c2", "#7f7f7f")

__all__ = [
    "plot_belief_error",
    "plot_entropy_modes",
    "plot_confusion",
    "plot_simplex_trajectories",
    "plot_dtr",
    "plot_gp_contamination",
    "plot_lambda_sensitivity",
    "lambda_sensitivity_table",
    "figures_from_trial",
]


def _save(fig: Figure, out_base: str | Path) -> list[Path]:
    """``out_base``.png and .pdf, each written atomically (a failed write keeps the old)."""
    base = Path(out_base)
    paths = [base.with_name(base.name + ".png"), base.with_name(base.name + ".pdf")]
    for path, dpi in zip(paths, (150, "figure")):
        with atomic_output(path) as tmp:
            fig.savefig(tmp, format=path.suffix[1:], dpi=dpi, bbox_inches="tight")
    return paths


_STYLES: tuple[Any, ...] = ("-", "--", ":", "-.")


def line_style(i: int) -> Any:
    """A line style distinct for every index: the four named ones, then dash patterns
    (on, off) that no earlier index uses."""
    if i < len(_STYLES):
        return _STYLES[i]
    k = i - len(_STYLES)
    return (0, (1.0 + 2.0 * (k // 2), 1.5, 1.0, 1.5) if k % 2 else (6.0 + 2.0 * k, 2.0))


def _color(name: str, i: int) -> str:
    return METHOD_COLORS.get(name, _CYCLE[i % len(_CYCLE)])


def _mean_band(y: ArrayLike) -> tuple[NDArray[Any], NDArray[Any] | None]:
    """(T,) -> (y, None); (n, T) -> (mean, std) over trials (NaNs ignored)."""
    arr = np.asarray(y, dtype=float)
    if arr.ndim == 1:
        return arr, None
    with np.errstate(all="ignore"):
        return np.nanmean(arr, axis=0), np.nanstd(arr, axis=0)


def plot_belief_error(
    t: ArrayLike,
    belief: ArrayLike,
    error: ArrayLike,
    out_base: str | Path,
    *,
    kind: ArrayLike | None = None,
    title: str | None = None,
) -> list[Path]:
    """Mode belief b_t(τ) as a stacked area, shape error e_t (red) on a second axis.

    Args:
        t: (N,) time (s). belief: (N, 3) rows over (decoupled, coupled, blocked).
        error: (N,) mean target-shape error e_t (mm).
        kind: optional (N,) cycle kinds (0 probe / 1 task / 2 hold): probe cycles are
            marked by a tick strip along the top.
    """
    t = np.asarray(t, float)
    b = np.nan_to_num(np.asarray(belief, float).reshape(-1, 3))
    fig = Figure(figsize=(6.4, 3.0))
    ax = fig.add_subplot()
    ax.stackplot(t, b.T, colors=MODE_COLORS, alpha=0.55, labels=MODE_LABELS, linewidth=0)
    ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(r"Mode belief $b_t(\tau)$")
    if kind is not None:
        probe = np.asarray(kind) == 0
        ax.scatter(
            t[probe],
            np.full(probe.sum(), 0.985),
            marker="|",
            s=18,
            color="k",
            linewidths=0.6,
            label="probe",
        )
    ax2 = ax.twinx()
    err = np.asarray(error, float)
    ax2.plot(
        t,
        err,
        color="red",
        lw=1.8,
        label=r"$e_t$",
        path_effects=[patheffects.withStroke(linewidth=3.6, foreground="white")],
    )
    ax2.set_ylabel(r"Shape error $e_t$ (mm)", color="red")
    top = float(np.nanmax(err)) if np.isfinite(err).any() else 0.0
    # from 0 with a margin of the whole span, so a nearly constant e_t (a Decoupled
    # trial) is not drawn along the top edge, under the probe ticks
    ax2.set_ylim(0, 1.15 * top if top > 0 else 1.0)
    handles, labels = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(  # below the axes: it covers no data
        handles + h2,
        labels + l2,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.2),
        fontsize=7,
        ncol=5,
        frameon=False,
    )
    if title:
        ax.set_title(title)
    return _save(fig, out_base)


def plot_entropy_modes(
    curves: Mapping[str, Mapping[str, tuple[ArrayLike, ArrayLike]]],
    out_base: str | Path,
    *,
    threshold: float | None = 0.25,
) -> list[Path]:
    """Belief entropy H(b_t) vs time, per mode, CADeT (solid) vs other variants (dashed).

    Args:
        curves: ``{mode: {variant: (t, H)}}``; mode is ``"decoupled"``/``"coupled"``/
            ``"blocked"`` (or 0/1/2 as strings), variant e.g. ``"CADeT"``,
            ``"No additional probing"``. ``H`` is (T,) or (n_trials, T) (mean drawn,
            ±1 s.d. shaded). The first variant of each mode is solid, others dashed.
        threshold: draw H_th (nat) as a dotted line; None to omit.
    """
    fig = Figure(figsize=(6.4, 3.2))
    ax = fig.add_subplot()
    variants: list[str] = []
    for mi, (mode, by_variant) in enumerate(curves.items()):
        key = str(mode).lower()
        k = MODE_NAMES.index(key) if key in MODE_NAMES else (int(key) if key.isdigit() else mi)
        color = MODE_COLORS[k % 3]
        for variant, (t, h) in by_variant.items():
            if variant not in variants:
                variants.append(variant)
            mean, sd = _mean_band(h)
            tt = np.asarray(t, float)
            ax.plot(tt, mean, linestyle=line_style(variants.index(variant)), color=color, lw=1.6)
            if sd is not None:
                ax.fill_between(tt, mean - sd, mean + sd, color=color, alpha=0.12, lw=0)
    for k, name in enumerate(MODE_LABELS):
        if any(str(m).lower() in (MODE_NAMES[k], str(k)) for m in curves):
            ax.plot([], [], "-", color=MODE_COLORS[k], label=name)
    for vi, variant in enumerate(variants):
        ax.plot([], [], linestyle=line_style(vi), color="k", label=variant)
    if threshold is not None:
        ax.axhline(threshold, color="0.5", ls=":", lw=1)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(r"Shannon entropy $H(b_t)$ (nat)")
    ax.set_ylim(0, max(1.2, np.log(3) + 0.05))
    ax.set_xlim(left=0)
    ax.legend(fontsize=7, ncol=3, loc="upper right", frameon=False)
    return _save(fig, out_base)


def plot_confusion(
    matrices: Mapping[str, tuple[Sequence[str], ArrayLike]],
    out_base: str | Path,
    *,
    normalize: bool = True,
) -> list[Path]:
    """Confusion matrices side by side (rows: true mode, columns: identified mode).

    Args:
        matrices: ``{panel title: (labels, counts)}``, counts (K, K) or (K, K+1) when a
            last "unidentified" column is present (then labels has K+1 entries, the
            first K naming the rows).
        normalize: colour and annotate row-normalised percentages (counts in brackets).
    """
    n = len(matrices)
    fig = Figure(figsize=(3.2 * n, 3.0))
    for i, (name, (labels, m)) in enumerate(matrices.items()):
        ax = fig.add_subplot(1, n, i + 1)
        cm = np.asarray(m, float)
        rows = cm.sum(axis=1, keepdims=True)
        with np.errstate(all="ignore"):
            frac = np.where(rows > 0, cm / rows, 0.0)
        shown = frac if normalize else cm
        ax.imshow(shown, cmap="Blues", vmin=0, vmax=1 if normalize else max(cm.max(), 1))
        for r in range(cm.shape[0]):
            for c in range(cm.shape[1]):
                txt = (
                    f"{100 * frac[r, c]:.0f}%\n({int(cm[r, c])})"
                    if normalize
                    else f"{int(cm[r, c])}"
                )
                ax.text(
                    c,
                    r,
                    txt,
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if frac[r, c] > 0.6 else "black",
                )
        labels = list(labels)
        ax.set_xticks(range(cm.shape[1]), labels[: cm.shape[1]], fontsize=7, rotation=30)
        ax.set_yticks(range(cm.shape[0]), labels[: cm.shape[0]], fontsize=7)
        ax.set_xlabel("Identified mode", fontsize=8)
        if i == 0:
            ax.set_ylabel("True mode", fontsize=8)
        ax.set_title(name, fontsize=9)
    fig.tight_layout()
    return _save(fig, out_base)


def plot_simplex_trajectories(
    trajectories: Mapping[str, ArrayLike] | Sequence[ArrayLike],
    out_base: str | Path,
    *,
    cmap: str = "viridis",
) -> list[Path]:
    """Belief trajectories on the 2-simplex, one panel each.

    Args:
        trajectories: (N_i, 3) belief arrays, as a list (panels titled (a), (b), ...) or
            ``{title: belief}``. The colour gradient shows time; the start is a green
            circle, the end a red square, as in the paper.
    """
    items = (
        list(trajectories.items())
        if isinstance(trajectories, Mapping)
        else [(f"({chr(97 + i)})", b) for i, b in enumerate(trajectories)]
    )
    n = max(len(items), 1)
    fig = Figure(figsize=(3.0 * n, 2.8))
    tri = np.vstack([VERTICES, VERTICES[:1]])
    for i, (title, b) in enumerate(items):
        ax = fig.add_subplot(1, n, i + 1)
        ax.plot(tri[:, 0], tri[:, 1], color="0.3", lw=1)
        for v, name, color, dy in zip(
            VERTICES, (r"$\tau=0$", r"$\tau=1$", r"$\tau=2$"), MODE_COLORS, (-0.08, 0.04, -0.08)
        ):
            ax.text(v[0], v[1] + dy, name, ha="center", fontsize=8, color=color)
        xy = simplex_xy(np.asarray(b, dtype=float))
        xy = xy[np.isfinite(xy).all(axis=1)]
        if xy.shape[0] >= 2:
            segs = np.stack([xy[:-1], xy[1:]], axis=1)
            lc = LineCollection(list(segs), cmap=cmap, linewidths=1.8)
            lc.set_array(np.linspace(0, 1, segs.shape[0]))
            ax.add_collection(lc)
        if xy.shape[0]:
            ax.plot(*xy[0], "o", color="#2ca02c", ms=7, zorder=3)
            ax.plot(*xy[-1], "s", color="#d62728", ms=6, zorder=3)
        ax.set_xlim(-0.1, 1.1)
        ax.set_ylim(-0.15, 1.0)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(title, fontsize=9)
    return _save(fig, out_base)


def _time_curves(
    curves: Mapping[str, tuple[ArrayLike, ArrayLike]],
    out_base: str | Path,
    ylabel: str,
    scale: float = 1.0,
    styles: Mapping[str, str] | None = None,
) -> list[Path]:
    fig = Figure(figsize=(6.4, 3.2))
    ax = fig.add_subplot()
    for i, (name, (t, y)) in enumerate(curves.items()):
        mean, sd = _mean_band(y)
        tt = np.asarray(t, float)
        color = _color(name, i)
        ax.plot(tt, scale * mean, (styles or {}).get(name, "-"), color=color, lw=1.6, label=name)
        if sd is not None:
            ax.fill_between(
                tt, scale * (mean - sd), scale * (mean + sd), color=color, alpha=0.12, lw=0
            )
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=3, frameon=False)
    return _save(fig, out_base)


def plot_dtr(
    curves: Mapping[str, tuple[ArrayLike, ArrayLike]], out_base: str | Path, *, percent: bool = True
) -> list[Path]:
    """Deformation transmission ratio α_t vs time for CADeT and the baselines.

    Args:
        curves: ``{method: (t, dtr)}`` with dtr (T,) or (n_trials, T) as a fraction
            (α in [0, 1]); drawn in percent unless ``percent=False``.
    """
    return _time_curves(
        curves,
        out_base,
        r"DTR $\alpha_t$ (%)" if percent else r"DTR $\alpha_t$",
        100.0 if percent else 1.0,
    )


def plot_gp_contamination(
    curves: Mapping[str, tuple[ArrayLike, ArrayLike]], out_base: str | Path
) -> list[Path]:
    """Shape error vs time under GP update strategies (``{"Gated"|"Clean"|"Direct update"|...:
    (t, error_mm)}``; error (T,) or (n_trials, T)). "Clean" is dashed, as in the paper."""
    return _time_curves(curves, out_base, r"Mean shape error $e_t$ (mm)", styles={"Clean": "--"})


_LAMBDA_COLUMNS = (
    ("accuracy", "Mode accuracy (%)"),
    ("blocked_recall", "Blocked recall (%)"),
    ("b_to_d", "B→D rate (%)"),
)


def lambda_sensitivity_table(rows: Sequence[Mapping[str, float]]) -> str:
    """The λ_b sensitivity table as LaTeX (same columns as the paper's tab:lambda_sensitivity).

    Each row: ``lambda_b``, ``accuracy``, ``blocked_recall``, ``b_to_d`` (percent),
    ``conv_time_mean`` and ``conv_time_std`` (s; NaN when never converged).
    """
    lines = [
        r"\begin{tabular}{ccccc}",
        r"\hline",
        r"$\lambda_{\mathrm{b}}$ & Mode Acc. (\%) & Blocked Recall (\%) & "
        r"B$\rightarrow$D (\%) & Belief Conv. Time (s) \\",
        r"\hline",
    ]
    for r in rows:
        mean, sd = r["conv_time_mean"], r.get("conv_time_std", float("nan"))
        conv = (
            "never converged"
            if not math.isfinite(mean)
            else (f"${mean:.1f} \\pm {sd:.1f}$" if math.isfinite(sd) else f"${mean:.1f}$")
        )
        lines.append(
            f"${r['lambda_b']:g}$ & ${r['accuracy']:.1f}$ & ${r['blocked_recall']:.1f}$"
            f" & ${r['b_to_d']:.1f}$ & {conv} \\\\"
        )
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def plot_lambda_sensitivity(
    rows: Sequence[Mapping[str, float]], out_base: str | Path
) -> list[Path]:
    """λ_b sensitivity: rates vs λ_b (left), belief-convergence time ± s.d. (right).

    ``rows`` as in :func:`lambda_sensitivity_table`; also writes ``out_base.tex``
    (the table) and returns it after the PNG and PDF.
    """
    lam = np.array([r["lambda_b"] for r in rows], float)
    order = np.argsort(lam)
    fig = Figure(figsize=(6.4, 2.8))
    ax = fig.add_subplot(1, 2, 1)
    for i, (key, label) in enumerate(_LAMBDA_COLUMNS):
        y = np.array([rows[j][key] for j in order], float)
        ax.plot(lam[order], y, "o-", color=_CYCLE[i], label=label, ms=4)
    ax.set_xlabel(r"$\lambda_{\mathrm{b}}$")
    ax.set_ylabel("%")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=6, frameon=False)
    ax2 = fig.add_subplot(1, 2, 2)
    mean = np.array([rows[j]["conv_time_mean"] for j in order], float)
    sd = np.array([rows[j].get("conv_time_std", 0.0) for j in order], float)
    ax2.errorbar(lam[order], mean, yerr=np.nan_to_num(sd), fmt="s-", color="k", capsize=3, ms=4)
    ax2.set_xlim(ax.get_xlim())  # the same λ_b axis, whatever converged
    never = ~np.isfinite(mean)
    if never.any():
        ax2.text(
            0.5,
            0.5,
            "never converged at λ_b = " + ", ".join(f"{v:g}" for v in lam[order][never]),
            transform=ax2.transAxes,
            ha="center",
            va="center",
            fontsize=7,
            wrap=True,
        )
    ax2.set_xlabel(r"$\lambda_{\mathrm{b}}$")
    ax2.set_ylabel("Belief conv. time (s)")
    fig.tight_layout()
    paths = _save(fig, out_base)
    tex = Path(out_base).with_name(Path(out_base).name + ".tex")
    write_text_atomic(tex, lambda_sensitivity_table([rows[j] for j in order]))
    return [*paths, tex]


def figures_from_trial(trial_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """The belief/error and simplex figures of one trial directory (``cadet run --out``).

    Writes ``belief_error.{png,pdf}`` and ``simplex.{png,pdf}`` into ``out_dir``
    (default: the trial directory).
    """
    from cadet_ppl.trial_log import load_trial

    log = load_trial(trial_dir)
    out = Path(out_dir) if out_dir is not None else Path(trial_dir)
    title = log.summary.get("scenario")
    paths = plot_belief_error(
        log["t"],
        log["belief"],
        log["error"],
        out / "belief_error",
        kind=log["kind"],
        title=str(title) if title else None,
    )
    paths += plot_simplex_trajectories({str(title or "trial"): log["belief"]}, out / "simplex")
    return paths
