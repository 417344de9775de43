"""A tiny `cadet eval modes`: the suite, its files, resume and executor invariance."""

import json

import pytest

from cadet_ppl.cli import main
from cadet_ppl.config import CadetConfig
from cadet_ppl.experiments import modes
from cadet_ppl.experiments.modes import mode_specs
from cadet_ppl.experiments.suite import run_suite

CFG = CadetConfig(planner="osqp")


def _strip(results):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in results]


def test_tiny_suite_writes_tables_and_resumes(tmp_path, capsys):
    out = tmp_path / "modes"
    argv = [
        "eval",
        "modes",
        "--trials-per-mode",
        "1",
        "--policy",
        "eig",
        "none",
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--max-cycles",
        "60",
    ]
    assert main(argv) == 0
    s = json.loads((out / "eig_lb0.4" / "summary.json").read_text())
    for key in (
        "accuracy",
        "blocked_recall",
        "blocked_to_decoupled",
        "confusion",
        "belief_conv_time_s",
        "probe_count",
        "trials",
        "wall_time_s",
    ):
        assert key in s
    assert s["trials"] == 3 and s["confusion"]["labels"] == ["decoupled", "coupled", "blocked"]
    assert (out / "eig_lb0.4" / "trials.csv").read_text().count("\n") == 4
    report = (out / "report.md").read_text()
    assert "99.3 %" in report  # the paper's figure beside ours
    trial_files = sorted((out / "trials" / "eig_lb0.4").glob("*.json"))
    assert len(trial_files) == 3
    stamp = [f.stat().st_mtime_ns for f in trial_files]
    assert main(argv) == 0  # resume: nothing rerun
    assert [f.stat().st_mtime_ns for f in trial_files] == stamp


def test_results_identical_across_worker_counts():
    specs = mode_specs(1, 10000, CFG, max_cycles=40)
    a = run_suite(specs, workers=1, progress=False)
    b = run_suite(specs, workers=2, progress=False)
    assert _strip(a) == _strip(b)


def test_results_identical_on_ray():
    pytest.importorskip("ray")
    specs = mode_specs(1, 10000, CFG, max_cycles=30)[:2]
    a = run_suite(specs, workers=1, progress=False)
    b = run_suite(specs, workers=2, executor="ray", progress=False)
    assert _strip(a) == _strip(b)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--policy", "greedy"], "invalid choice"),
        (["--scenario", "liver"], "liver"),
        (["--lambda-b", "1.5"], "lambda-b"),
        (["--trials-per-mode", "0"], "trials-per-mode"),
        (["--config", "/nonexistent/c.toml"], "cannot read"),
    ],
)
def test_bad_input_exits_nonzero_and_writes_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / "bad"
    with pytest.raises(SystemExit) if needle == "invalid choice" else _nullcontext():
        rc = main(["eval", "modes", "--out", str(out), *argv])
        assert rc == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_config_lambda_b_is_used_when_no_sweep_is_given(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\nlambda_b = 0.6\nplanner = 'osqp'\n")
    out = tmp_path / "m"
    argv = [
        "eval",
        "modes",
        "--trials-per-mode",
        "1",
        "--config",
        str(cfg),
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-progress",
        "--max-cycles",
        "25",
    ]
    assert main(argv) == 0
    s = json.loads((out / "eig_lb0.6" / "summary.json").read_text())
    assert s["lambda_b"] == 0.6


def test_resume_never_reuses_a_trial_of_another_config(tmp_path):
    """Same trial key, another controller config: the file is rerun, not reused."""
    from cadet_ppl.config import CadetConfig
    from cadet_ppl.experiments.trial import TrialSpec

    def spec(cfg):
        return TrialSpec(scenario="pancreas", seed=10001, config=cfg, max_cycles=30)

    a = run_suite([spec(CadetConfig())], out=tmp_path, progress=False)[0]
    (path,) = (tmp_path / "trials" / "trials").glob("*.json")
    stamp = path.stat().st_mtime_ns
    again = run_suite([spec(CadetConfig())], out=tmp_path, progress=False)[0]
    assert path.stat().st_mtime_ns == stamp and again == a  # resumed
    b = run_suite([spec(CadetConfig(lambda_b=0.6))], out=tmp_path, progress=False)[0]
    assert b["config"]["lambda_b"] == 0.6 and b["lambda_b"] == 0.6
    assert json.loads(path.read_text())["config"]["lambda_b"] == 0.6  # overwritten
    # a file written by an older trial runner (no approach DTR, no task_dtr curve)
    old = {k: v for k, v in b.items() if k not in ("schema", "approach_dtr")}
    old["curves"] = {k: v for k, v in b["curves"].items() if k != "task_dtr"}
    path.write_text(json.dumps(old))
    c = run_suite([spec(CadetConfig(lambda_b=0.6))], out=tmp_path, progress=False)[0]

    def same(r):
        return {k: v for k, v in r.items() if k != "wall_time_s"}

    assert c["schema"] == b["schema"] and "task_dtr" in c["curves"]  # rerun, not reused
    assert same(c) == same(b) == same(json.loads(path.read_text()))
    # another cycle limit or stopping rule: rerun too (a tiny run into a full run's dir)
    for other in (
        TrialSpec(scenario="pancreas", seed=10001, config=CadetConfig(lambda_b=0.6), max_cycles=12),
        TrialSpec(
            scenario="pancreas",
            seed=10001,
            config=CadetConfig(lambda_b=0.6),
            max_cycles=30,
            early_stop=False,
        ),
    ):
        d = run_suite([other], out=tmp_path, progress=False)[0]
        assert d["run"] == {"max_cycles": other.max_cycles, "early_stop": other.early_stop}
        assert json.loads(path.read_text())["run"] == d["run"]
    assert d["cycles"] == 30  # not the 12-cycle trial's file


def test_lambda_figure_table_is_in_percent(tmp_path):
    pytest.importorskip("matplotlib")
    suites = {
        f"eig_lb{lb:g}": {
            "policy": "eig",
            "lambda_b": lb,
            "accuracy": acc,
            "blocked_recall": rec,
            "blocked_to_decoupled": b_to_d,
            "belief_conv_time_s": {"mean": 1.0, "sd": 0.1},
        }
        for lb, acc, rec, b_to_d in ((0.2, 0.833, 0.5, 0.44), (0.95, 0.99, 0.97, None))
    }
    paths = modes.write_lambda_figure(tmp_path, suites)
    tex = next(p for p in paths if p.suffix == ".tex").read_text()
    assert "$0.2$ & $83.3$ & $50.0$ & $44.0$" in tex
    assert "$0.95$ & $99.0$ & $97.0$ & $nan$" in tex  # no B→D value: NaN, not 0
    assert modes.write_lambda_figure(tmp_path, dict(list(suites.items())[:1])) == []


def test_the_paper_column_is_empty_where_the_paper_reports_no_such_setting():
    """eig at λ_b = 0.5 printed the paper's λ_b = 0.4 numbers, and random at any λ_b
    the paper's random-probing ones (measured at 0.4 only)."""
    from cadet_ppl.experiments.modes import paper_row

    assert paper_row("eig", 0.5) == {} and paper_row("random", 0.8) == {}
    assert paper_row("none", 0.2) == {} and paper_row("mi", 0.4) == {}
    r = paper_row("eig", 0.2)
    assert (r["accuracy"], r["blocked_to_decoupled"], r["probe_count"]) == (0.98, 0.04, None)
    r = paper_row("eig", 0.4)
    assert (r["accuracy"], r["blocked_to_decoupled"], r["probe_count"]) == (0.993, 0.0, [6.7, 1.1])
    assert paper_row("random", 0.4)["accuracy"] == 0.94
    assert paper_row("none", 0.4) == {"blocked_to_decoupled": 0.92}


def test_curves_take_the_trials_own_times():
    """The entropy, DTR and error curves assumed a 0.1 s cycle: a 0.2 s scene's
    5.8 s trial was drawn ending at 2.9 s."""
    from cadet_ppl.experiments.manipulation import cycle_times, mean_curve
    from cadet_ppl.experiments.modes import entropy_curves

    def trial(n):
        t = [0.2 * k for k in range(n)]
        return {
            "true_mode": "coupled",
            "curves": {"t": t, "entropy": [1.0] * n, "error": [2.0] * n},
        }

    results = [trial(30), trial(12)]
    assert entropy_curves(results)["coupled"]["t"][-1] == 5.8
    assert mean_curve(results, "error")["t"][-1] == 5.8
    assert cycle_times([trial(3)], 5) == [0.0, 0.2, 0.4, 0.6, 0.8]
    assert cycle_times([], 3) == [0.0, 0.1, 0.2]
