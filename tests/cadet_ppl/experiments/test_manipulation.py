"""`cadet eval manipulation` (tiny) and the metric helpers it shares."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("sim2d", reason="sim2d (the pymunk plant) is not importable")

from cadet_ppl.experiments import manipulation  # noqa: E402


def test_conv_time_and_task_metrics_exact():
    r = {
        "curves": {"t": [0.0, 0.1, 0.2, 0.3], "error": [9.0, 6.0, 4.0, 3.0]},
        "success": True,
        "task_time_s": 0.4,
        "average_dtr": 0.5,
        "final_error_mm": 3.0,
        "probes": 2,
    }
    bad = dict(
        r,
        curves={"t": [0.0, 0.1], "error": [9.0, 8.0]},
        success=False,
        task_time_s=None,
        average_dtr=0.1,
        final_error_mm=8.0,
        probes=0,
    )
    assert manipulation.conv_time(r, 5.0) == pytest.approx(0.2)
    assert manipulation.conv_time(bad, 5.0) is None
    m = manipulation.task_metrics([r, bad], 5.0)
    assert m["success_rate"] == 0.5 and m["task_time_s"]["mean"] == pytest.approx(0.4)
    assert m["average_dtr"] == pytest.approx(0.3) and m["conv_time_s"]["n"] == 1
    c = manipulation.mean_curve([r, bad], "error")
    assert c["mean"][-1] == pytest.approx((3.0 + 8.0) / 2)  # padded with the last value


def test_unpadded_curve_counts_only_the_values_present():
    a = {"curves": {"task_dtr": [None, 0.2, 0.4, None]}}
    b = {"curves": {"task_dtr": [None, 0.6]}}
    old = {"curves": {}}  # a trial file without the column
    c = manipulation.mean_curve([a, b, old], "task_dtr", pad=False)
    assert c["t"] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert c["mean"][0] is None and c["mean"][3] is None  # no trial has a value there
    assert c["mean"][1] == pytest.approx(0.4) and c["sd"][1] == pytest.approx(0.2)
    assert c["mean"][2] == pytest.approx(0.4)  # b ended: a alone, not b's last value


def test_tiny_manipulation_runs_and_resumes(tmp_path):
    argv = [
        "--trials",
        "1",
        "--max-cycles",
        "40",
        "--workers",
        "1",
        "--no-progress",
        "--variant",
        "full",
        "hard_mode_mpc",
        "--out",
        str(tmp_path),
    ]
    assert manipulation.main(argv) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s) == {"full", "hard_mode_mpc"}
    for v in s.values():
        assert {"success_rate", "task_time_s", "average_dtr", "error_curve"} <= set(v)
    assert "paper" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "full" / "trials.csv").is_file()
    first = {k: {kk: vv for kk, vv in v.items() if kk != "wall_time_s"} for k, v in s.items()}
    assert manipulation.main(argv) == 0  # resumes from the per-trial files
    again = json.loads((tmp_path / "summary.json").read_text())
    assert first == {
        k: {kk: vv for kk, vv in v.items() if kk != "wall_time_s"} for k, v in again.items()
    }


@pytest.mark.parametrize(
    "argv",
    [
        ["--trials", "0"],
        ["--workers", "0"],
        ["--scenario", "no_such_scene"],
        ["--max-cycles", "0"],
        ["--config", "/nonexistent/c.toml"],
    ],
)
def test_bad_input_writes_nothing(tmp_path, argv):
    out = tmp_path / "out"
    with pytest.raises(ValueError):
        manipulation.main(argv + ["--out", str(out), "--no-progress"])
    assert not out.exists()


def test_config_reaches_every_trial(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\ncontrol_weight = 0.7\nplanner = 'osqp'\n")
    out = tmp_path / "m"
    argv = ["--trials", "1", "--max-cycles", "15", "--workers", "1", "--no-progress"]
    argv += ["--variant", "full", "--config", str(cfg), "--out", str(out)]
    assert manipulation.main(argv) == 0
    trials = list((out / "trials").rglob("*.json"))
    assert trials
    for f in trials:
        c = json.loads(f.read_text())["config"]
        assert (c["control_weight"], c["planner"]) == (0.7, "osqp")
