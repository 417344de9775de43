"""`cadet eval all` (tiny): every part runs and one report puts numbers beside the paper's."""

from __future__ import annotations

import importlib.util
import json

import pytest

pytest.importorskip("sim2d", reason="sim2d (the pymunk plant) is not importable")

from cadet_ppl.experiments import all_eval  # noqa: E402


def test_tiny_all(tmp_path, monkeypatch):
    from cadet_ppl.experiments import modes

    drawn: list[list[str]] = []  # the suites each drawing of the mode figures saw
    draw = modes.write_figures

    def spy(fig_dir, suites, per_trial):
        drawn.append(sorted(suites))
        return draw(fig_dir, suites, per_trial)

    monkeypatch.setattr(modes, "write_figures", spy)
    argv = [
        "--trials",
        "1",
        "--max-cycles",
        "25",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(tmp_path),
    ]
    assert all_eval.main(argv) == 0
    # Fig. entropy and the confusion matrices compare the probing policies: drawn
    # once, from the policy run, and not redrawn from the λ_b sweep
    assert drawn == [sorted(f"{p}_lb0.4" for p in all_eval.MODE_POLICIES)]
    text = (tmp_path / "report.md").read_text()
    for part in (
        "Mode identification",
        "Component ablation",
        "Comparison with existing",
        "Robustness",
        "Headline",
    ):
        assert part in text
    assert "paper" in text.lower()
    assert (
        "| transient block, average DTR: CADeT (ε = 0, release test 1.8 mm, "
        "re-checks after 20 cycles) / "
        "CADeT's other settings and ablations / the baselines |" in text
    )
    # the paper's figures by default, each listed in the report
    if importlib.util.find_spec("matplotlib"):
        for fig in (
            "modes/figures/entropy.png",
            "modes/figures/lambda_sensitivity.png",
            "baselines/fig_dtr.png",
            "robustness/fig_gp_contamination.png",
        ):
            assert (tmp_path / fig).is_file(), fig
            assert f"- `{fig}`" in text
    # without figures, the report lists none (not the files an earlier run left)
    assert all_eval.main([*argv, "--no-figures"]) == 0
    assert "## Figures" not in (tmp_path / "report.md").read_text()
    walls = json.loads((tmp_path / "wall_time_s.json").read_text())
    assert set(walls) == {"modes", "manipulation", "baselines", "robustness"}
    modes = sorted(p.name for p in (tmp_path / "modes").iterdir() if p.is_dir())
    assert "eig_lb0.95" in modes and "none_lb0.4" in modes


def test_bad_input_writes_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError):
        all_eval.main(["--trials", "0", "--out", str(out), "--no-progress"])
    with pytest.raises(ValueError):
        all_eval.main(["--scenario", "nope", "--out", str(out), "--no-progress"])
    assert not out.exists()
