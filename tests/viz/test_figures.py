"""viz/figures.py: every figure is written as PNG + PDF from tiny data and is not blank."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from viz import figures
from viz.synthetic import synthetic_frames


def ink_fraction(png) -> float:
    """Fraction of pixels that are not (near-)white background."""
    img = imread(png)[..., :3]
    return float((img.min(axis=-1) < 0.9).mean())


def check(paths, min_ink: float = 0.01) -> None:
    png, pdf = paths[0], paths[1]
    assert png.suffix == ".png" and pdf.suffix == ".pdf"
    assert pdf.read_bytes()[:4] == b"%PDF"
    assert ink_fraction(png) > min_ink


@pytest.fixture(scope="module")
def tiny():
    fr = synthetic_frames(30, seed=1)
    return {
        "t": np.array([f["t"] for f in fr]),
        "b": np.array([f["belief"] for f in fr]),
        "e": np.array([f["error"] for f in fr]),
        "h": np.array([f["entropy"] for f in fr]),
        "k": np.array([f["kind"] for f in fr]),
    }


def test_belief_error(tmp_path, tiny):
    check(
        figures.plot_belief_error(
            tiny["t"], tiny["b"], tiny["e"], tmp_path / "a" / "be", kind=tiny["k"], title="tiny"
        ),
        min_ink=0.15,
    )


def test_entropy_modes(tmp_path, tiny):
    t, h = tiny["t"], tiny["h"]
    rng = np.random.default_rng(0)
    curves = {
        m: {"CADeT": (t, h), "No additional probing": (t, 0.65 + 0.05 * rng.random((4, t.size)))}
        for m in ("decoupled", "coupled", "blocked")
    }
    check(figures.plot_entropy_modes(curves, tmp_path / "entropy"))


def test_confusion(tmp_path):
    labels = ("D", "C", "B")
    m1 = np.array([[48, 1, 1], [0, 50, 0], [46, 0, 4]])
    m2 = np.array([[50, 0, 0], [0, 50, 0], [1, 0, 49]])
    paths = figures.plot_confusion(
        {"No probing": (labels, m1), "CADeT": (labels, m2)}, tmp_path / "cm"
    )
    check(paths, min_ink=0.05)


def test_simplex(tmp_path, tiny):
    check(
        figures.plot_simplex_trajectories(
            [tiny["b"], tiny["b"][::-1], tiny["b"][:3]], tmp_path / "simplex"
        )
    )
    check(figures.plot_simplex_trajectories({"one": tiny["b"]}, tmp_path / "simplex1"))


def test_dtr_and_gp(tmp_path, tiny):
    t = tiny["t"]
    dtr = {
        m: (t, (0.05 * i + 0.2) * (1 - np.exp(-t)))
        for i, m in enumerate(("CADeT", "GP-WRM", "Online GPR", "Jacobian", "FEM"))
    }
    check(figures.plot_dtr(dtr, tmp_path / "dtr"))
    gp = {
        "Gated": (t, tiny["e"]),
        "Clean": (t, tiny["e"] * 0.9),
        "Direct update": (t, np.vstack([tiny["e"] * 1.3, tiny["e"] * 1.5])),
    }
    check(figures.plot_gp_contamination(gp, tmp_path / "gp"))


def test_lambda_sensitivity(tmp_path):
    rows = [
        dict(
            lambda_b=lb, accuracy=a, blocked_recall=r, b_to_d=bd, conv_time_mean=m, conv_time_std=s
        )
        for lb, a, r, bd, m, s in [
            (0.2, 98.0, 94.0, 4.0, 15.4, 0.5),
            (0.4, 99.3, 98.0, 0.0, 13.2, 0.4),
            (0.95, 91.3, 82.0, 18.0, 20.2, 2.4),
        ]
    ]
    paths = figures.plot_lambda_sensitivity(rows[::-1], tmp_path / "lam")
    check(paths)
    tex = paths[2].read_text()
    assert tex.count(r"\\") == 4 and "$0.4$ & $99.3$" in tex  # header + 3 rows, sorted


def test_figures_from_trial(tmp_path, trial_dir):
    paths = figures.figures_from_trial(trial_dir, tmp_path)
    assert [p.name for p in paths] == [
        "belief_error.png",
        "belief_error.pdf",
        "simplex.png",
        "simplex.pdf",
    ]
    check(paths[:2], min_ink=0.15)
    check(paths[2:])


def test_a_failed_figure_write_keeps_the_previous_files(tmp_path, monkeypatch):
    """savefig wrote straight onto the .png: a full disk left a truncated figure."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from viz import figures

    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    png, pdf = figures._save(fig, tmp_path / "f")
    good = png.read_bytes(), pdf.read_bytes()

    def failing(self, fname, **kw):
        with open(fname, "wb") as fh:
            fh.write(b"\x89PNG partial")
        raise OSError(27, "File too large")

    monkeypatch.setattr(Figure, "savefig", failing)
    with pytest.raises(OSError, match="File too large") as exc:
        figures._save(fig, tmp_path / "f")
    assert exc.value.filename == str(png)  # the CLI's one line names the output
    assert (png.read_bytes(), pdf.read_bytes()) == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png"]  # no temporaries


def test_lambda_sensitivity_says_never_converged_and_styles_stay_distinct(tmp_path):
    """NaN convergence times left a blank panel on a -0.05..0.05 axis and "nan ± nan"
    in the table; a fifth variant reused the first one's line style."""
    rows = [
        dict(
            lambda_b=lb,
            accuracy=50.0,
            blocked_recall=0.0,
            b_to_d=100.0,
            conv_time_mean=m,
            conv_time_std=s,
        )
        for lb, m, s in [(0.3, float("nan"), float("nan")), (0.5, 1.5, float("nan"))]
    ]
    paths = figures.plot_lambda_sensitivity(rows, tmp_path / "lam")
    tex = paths[2].read_text()
    assert "nan" not in tex and "never converged" in tex and "$1.5$" in tex
    styles = [str(figures.line_style(i)) for i in range(12)]
    assert len(set(styles)) == 12


def test_belief_error_axis_shows_a_nearly_constant_error(tmp_path):
    """A Decoupled trial's e_t (25.9-26.1 mm) sat in the top 1 % of its axis, under
    the probe ticks and the legend."""
    from matplotlib.figure import Figure

    seen = {}
    real = Figure.savefig

    def spy(self, *args, **kwargs):
        seen["ylim"] = self.axes[1].get_ylim()
        seen["legend_y"] = (
            self.axes[0]
            .get_legend()
            .get_bbox_to_anchor()
            .transformed(self.axes[0].transAxes.inverted())
            .y0
        )
        return real(self, *args, **kwargs)

    t = np.arange(40) * 0.1
    b = np.tile([0.9, 0.05, 0.05], (40, 1))
    err = 26.0 + 0.1 * np.sin(t)
    Figure.savefig = spy
    try:
        figures.plot_belief_error(t, b, err, tmp_path / "be", kind=np.zeros(40, int))
    finally:
        Figure.savefig = real
    lo, hi = seen["ylim"]
    assert lo == 0.0 and err.max() < 0.9 * hi  # well below the top edge
    assert seen["legend_y"] < 0  # below the axes
