"""Bad input fails before any file is written: baseline extras, drawn scenario files, flags."""

from __future__ import annotations

from pathlib import Path

import pytest

import sim2d
from cadet_ppl.cli import main

SUITE = ["--trials", "1", "--workers", "1", "--max-cycles", "20", "--no-progress"]


@pytest.mark.parametrize(
    "command",
    [
        ["eval", "baselines", "--method", "jacobian_based", "--adhesion-density", "1.0", *SUITE],
        ["eval", "baselines", "--method", "cadet", "jacobian_based", *SUITE],
        ["eval", "robustness", "--part", "persistent_block", *SUITE],
    ],
)
@pytest.mark.parametrize("gain", ['"fast"', "-1.0", "true"])
def test_a_bad_baseline_gain_is_refused_before_any_trial(tmp_path, capsys, command, gain):
    cfg = tmp_path / "gain.toml"
    cfg.write_text(f"[controller.extra]\nbaseline_gain = {gain}\n")
    out = tmp_path / "out"
    assert main([*command, "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "[controller.extra] baseline_gain" in err and "expected a finite number > 0" in err
    assert not out.exists()


def _bad_gap_scenario(tmp_path: Path) -> Path:
    src = Path(sim2d.__file__).parent / "scenarios" / "pancreas.toml"
    text = src.read_text()
    assert "gap_mm = [9.0, 12.0]" in text
    sc = tmp_path / "far_gap.toml"
    sc.write_text(text.replace("gap_mm = [9.0, 12.0]", "gap_mm = [60.0, 70.0]"))
    sim2d.load_scenario(sc)  # a valid file: only drawing a blocked trial fails
    return sc


@pytest.mark.parametrize(
    "command",
    [
        ["eval", "modes", "--trials-per-mode", "1", "--workers", "1", "--max-cycles", "20"],
        ["eval", "robustness", "--part", "persistent_block", *SUITE],
        ["eval", "robustness", "--part", "switches", *SUITE],
    ],
)
def test_a_scenario_file_failing_per_seed_is_refused_before_any_trial(tmp_path, capsys, command):
    sc = _bad_gap_scenario(tmp_path)
    out = tmp_path / "out"
    assert main([*command, "--no-progress", "--scenario", str(sc), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "obstacle.gap_mm" in err and "seed" in err
    assert not out.exists()


def test_robustness_draws_only_the_trials_of_its_parts(tmp_path):
    """A blocked-only problem does not refuse the contamination part (Coupled trials only)."""
    from cadet_ppl.experiments import robustness

    sc = _bad_gap_scenario(tmp_path)
    args = robustness.build_parser().parse_args(
        ["--part", "contamination", "--scenario", str(sc), "--out", str(tmp_path / "o")]
    )
    robustness.check_args(args)  # no error


@pytest.mark.parametrize("linger", ["-5", "nan"])
def test_run_refuses_a_negative_linger(capsys, linger):
    assert main(["run", "--linger", linger, "--quiet"]) == 2
    assert "--linger" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command",
    [
        ["eval", "modes", "--trials-per-mode", "1"],
        ["eval", "manipulation", "--trials", "1"],
    ],
)
def test_ray_address_without_the_ray_executor_is_refused(tmp_path, capsys, command):
    out = tmp_path / "out"
    assert main([*command, "--ray-address", "auto", "--out", str(out)]) == 2
    assert "--ray-address: only used with --executor ray" in capsys.readouterr().err
    assert not out.exists()
