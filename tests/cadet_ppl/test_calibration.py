"""Calibration of λ_b, R_noise and ε: model equivalence, recovery of known values, CLI."""

from __future__ import annotations

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine
from pyro.infer import Trace_ELBO, TraceEnum_ELBO

from cadet_ppl import calibration as cal
from cadet_ppl.config import load_config
from cadet_ppl.hmm import responses_from_log
from cadet_ppl.synthetic import SyntheticTrialSpec, write_trial
from cadet_ppl.trial_log import TrialRecorder, load_trial

TRUE_LAMBDA_B, TRUE_NOISE = 0.3, 0.5


@pytest.fixture(scope="module")
def blocked_log(tmp_path_factory):
    """Coupled, then Blocked for 30 cycles: λ_b and σ_R are identified."""
    spec = SyntheticTrialSpec(
        n_cycles=56,
        schedule=((0, 1), (25, 2)),
        lambda_b=TRUE_LAMBDA_B,
        target_noise_mm=TRUE_NOISE,
        seed=11,
    )
    return write_trial(tmp_path_factory.mktemp("blocked"), spec)


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    spec = SyntheticTrialSpec(n_cycles=14, schedule=((0, 1), (11, 2)), seed=4)
    return write_trial(tmp_path_factory.mktemp("tiny"), spec)


def _empty_guide() -> None:
    pass


def test_forward_factor_equals_pyro_markov_enumeration(tiny_log):
    """-ELBO at fixed globals: TraceEnum over every τ_t == the torch forward recursion."""
    trials = [responses_from_log(tiny_log)] * 2
    values = {
        "lambda_b": torch.tensor(0.35, dtype=torch.float64),
        "target_noise_mm": torch.tensor(0.4, dtype=torch.float64),
        "switch_prob": torch.tensor(0.07, dtype=torch.float64),
    }

    def model(enumeration):
        return poutine.condition(cal.calibration_model, data=values)(
            trials, enumeration=enumeration
        )

    enum = TraceEnum_ELBO(max_plate_nesting=0).loss(lambda: model("pyro"), _empty_guide)
    fwd = Trace_ELBO().loss(lambda: model("forward"), _empty_guide)
    assert enum == pytest.approx(fwd, abs=1e-8)


def test_svi_recovers_known_lambda_b_and_noise(blocked_log):
    # the synthetic J is constant: a small var_J floor (see responses_from_log)
    trials = [responses_from_log(blocked_log, coupling_var_floor=1e-4)]
    res = cal.calibrate_svi(trials, steps=250, num_draws=1000)
    assert res["lambda_b"].contains(TRUE_LAMBDA_B)
    # σ_R: within 20 % (its 90 % interval covers the truth in ~9 of 10 seeds; not this one)
    assert abs(res["target_noise_mm"].mean - TRUE_NOISE) < 0.2 * TRUE_NOISE
    assert not res["lambda_b"].contains(cal.PAPER_LAMBDA_B)
    assert res["lambda_b"].hi - res["lambda_b"].lo < 0.15
    assert res.expected_blocked_cycles == pytest.approx(30, abs=2)
    assert res.losses[-1] < res.losses[0]


def test_map_guide_and_tiny_nuts_agree_roughly(blocked_log):
    trials = [responses_from_log(blocked_log)]
    mp = cal.calibrate_svi(trials, steps=100, guide="delta")
    assert mp["lambda_b"].lo == mp["lambda_b"].hi
    init = {k: mp[k].mean for k in cal.PARAMS}
    nuts = cal.calibrate_nuts(trials, num_samples=10, warmup_steps=10, init=init, max_tree_depth=4)
    assert abs(nuts["lambda_b"].mean - TRUE_LAMBDA_B) < 0.08
    assert abs(mp["lambda_b"].mean - TRUE_LAMBDA_B) < 0.05
    assert nuts.samples["lambda_b"].shape == (10,)


@pytest.mark.slow
def test_nuts_interval_contains_truth_and_matches_svi(blocked_log):
    trials = [responses_from_log(blocked_log)]
    svi = cal.calibrate_svi(trials, steps=300)
    nuts = cal.calibrate_nuts(
        trials, num_samples=200, warmup_steps=200, init={k: svi[k].mean for k in cal.PARAMS}
    )
    assert nuts["lambda_b"].contains(TRUE_LAMBDA_B)
    assert abs(nuts["lambda_b"].mean - svi["lambda_b"].mean) < 0.02


def test_no_blocked_evidence_leaves_lambda_b_at_its_prior(tmp_path):
    d = write_trial(tmp_path / "c", SyntheticTrialSpec(n_cycles=30, schedule=((0, 1),), seed=5))
    res = cal.calibrate_svi([responses_from_log(d)], steps=80)
    assert res.expected_blocked_cycles < 3
    assert abs(res["lambda_b"].mean - 0.5) < 0.1  # Beta(2, 2) prior mean
    assert "prior-dominated" in cal.format_report([res])


def test_cli_writes_loadable_config_fragment(tmp_path, blocked_log, tiny_log, capsys):
    out = tmp_path / "cal" / "controller.toml"
    assert cal.main([str(blocked_log), str(tiny_log), "--steps", "60", "--out", str(out)]) == 0
    cfg = load_config(out)
    assert 0.2 < cfg.lambda_b < 0.4
    assert 0.3 < cfg.target_noise_mm < 0.7
    text = out.read_text()
    if "transition_epsilon left out" in text:
        assert cfg.transition_epsilon == 0.0
    else:
        assert 0.0 < cfg.transition_epsilon < 0.5
        assert cal.switch_entropy_floor(cfg.transition_epsilon) < 0.125
    assert "paper's fixed λ_b = 0.4" in capsys.readouterr().out


def test_switch_entropy_floor():
    assert cal.switch_entropy_floor(0.0) == 0.0
    assert cal.switch_entropy_floor(0.05) == pytest.approx(0.2332, abs=1e-3)
    p = np.array([0.98, 0.01, 0.01])
    assert cal.switch_entropy_floor(0.02) == pytest.approx(float(-(p * np.log(p)).sum()))


@pytest.mark.parametrize("case", ["missing", "empty", "short"])
def test_bad_input_raises_and_writes_nothing(tmp_path, blocked_log, case):
    out = tmp_path / "o.toml"
    bad = tmp_path / "bad"
    if case == "empty":
        bad.mkdir()
    elif case == "short":
        write_trial(bad, SyntheticTrialSpec(n_cycles=12, schedule=((0, 1),)))
        log = load_trial(bad)  # trimmed below N_0 + 2 cycles
        rec = TrialRecorder()
        for i in range(11):
            rec.append(**{k: v[i] for k, v in log.columns.items()})
        rec.write(bad, log.summary)
    match = {
        "missing": "no such trial directory",
        "empty": "not a trial directory",
        "short": "too few cycles",
    }[case]
    with pytest.raises(ValueError, match=match):
        cal.main([str(blocked_log), str(bad), "--steps", "2", "--out", str(out)])
    assert not out.exists() and not list(tmp_path.glob(".o.toml*"))


def test_cli_dispatch_exit_code_2(tmp_path, capsys):
    from cadet_ppl import cli

    assert cli.main(["calibrate", str(tmp_path / "missing")]) == 2
    assert "no such trial directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="at least one"):
        cal.calibrate_svi([])


def test_seeded_bit_for_bit_and_param_store_left_clean(tiny_log):
    pyro.clear_param_store()
    trials = [responses_from_log(tiny_log)]
    a = cal.calibrate_svi(trials, steps=6, num_draws=10)
    assert len(pyro.get_param_store()) == 0
    b = cal.calibrate_svi(trials, steps=6, num_draws=10)
    assert a.losses == b.losses
    assert all(np.array_equal(a.samples[k], b.samples[k]) for k in cal.PARAMS)


def test_calibration_leaves_the_callers_numpy_and_random_streams_alone(tiny_log):
    """pyro.set_rng_seed reseeds numpy's global and Python's random streams too; only
    torch's was restored, so a loop of calibrations repeated its callers' draws."""
    import random

    trials = [responses_from_log(tiny_log)]
    np.random.seed(5)  # noqa: NPY002
    random.seed(5)
    expected = (np.random.rand(3), [random.random() for _ in range(3)])  # noqa: NPY002
    np.random.seed(5)  # noqa: NPY002
    random.seed(5)
    got_np, got_py = [np.random.rand()], [random.random()]  # noqa: NPY002
    cal.calibrate_svi(trials, steps=3, num_draws=5)
    got_np.append(np.random.rand())  # noqa: NPY002
    got_py.append(random.random())
    cal.calibrate_nuts(trials, num_samples=2, warmup_steps=2)
    got_np.append(np.random.rand())  # noqa: NPY002
    got_py.append(random.random())
    np.testing.assert_array_equal(got_np, expected[0])
    assert got_py == expected[1]


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(noise_median_mm=0.0), "noise_median_mm=0.0"),
        (dict(noise_log_sd=-1.0), "noise_log_sd=-1.0"),
        (dict(lambda_b=(2.0,)), "lambda_b"),
        (dict(switch=(1.0, float("nan"))), "switch"),
    ],
)
def test_priors_are_checked_naming_the_field(kw, match):
    with pytest.raises(ValueError, match=f"CalibrationPriors.{match}"):
        cal.CalibrationPriors(**kw)


def test_calibrate_refuses_bad_flags_before_work(tmp_path, capsys):
    from cadet_ppl.cli import main as cadet_main

    for argv, flag in (
        (["--nuts", "-1"], "--nuts"),
        (["--lr", "-1"], "--lr"),
        (["--lr", "0"], "--lr"),
        (["--lr", "nan"], "--lr"),
        (["--lr", "2"], "--lr"),
        (["--seed", "-1"], "--seed"),
        (["--out", ""], "--out"),
    ):
        assert cadet_main(["calibrate", str(tmp_path / "nope"), *argv]) == 2
        err = capsys.readouterr().err
        assert flag in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_stuck_nuts_chain_is_flagged_and_not_written(tmp_path):
    from cadet_ppl.calibration import CalibrationResult, ParameterSummary, format_report

    flat = {k: np.full(20, 0.25) for k in ("lambda_b", "target_noise_mm", "switch_prob")}
    summ = {k: ParameterSummary(0.25, 0.25, 0.25) for k in flat}
    stuck = CalibrationResult("nuts", summ, flat, 1, 30, 5.0)
    assert stuck.effective_samples() == {k: 0.0 for k in flat}
    text = format_report([stuck, stuck])
    assert "NUTS effective samples (of 20)" in text and "barely moved" in text


def test_use_nuts_refuses_to_write_a_stuck_chain(tmp_path, tiny_log, monkeypatch):
    from cadet_ppl.calibration import CalibrationResult, ParameterSummary

    flat = {k: np.full(20, 0.25) for k in ("lambda_b", "target_noise_mm", "switch_prob")}
    summ = {k: ParameterSummary(0.25, 0.25, 0.25) for k in flat}
    stuck = CalibrationResult("nuts", summ, flat, 1, 30, 5.0)
    monkeypatch.setattr(cal, "calibrate_nuts", lambda *a, **k: stuck)
    out = tmp_path / "f.toml"
    argv = [str(tiny_log), "--steps", "5", "--nuts", "20", "--use", "nuts", "--out", str(out)]
    with pytest.raises(ValueError, match="effective samples; nothing written"):
        cal.main(argv)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_effective_samples_of_a_mixing_chain():
    from cadet_ppl.calibration import CalibrationResult, ParameterSummary

    rng = np.random.default_rng(0)
    iid = {k: rng.normal(size=400) for k in ("lambda_b", "target_noise_mm", "switch_prob")}
    walk = {k: np.cumsum(rng.normal(size=400)) for k in iid}  # strongly autocorrelated
    summ = {k: ParameterSummary(0.0, -1.0, 1.0) for k in iid}
    ess_iid = CalibrationResult("nuts", summ, iid, 1, 30, 5.0).effective_samples()
    ess_walk = CalibrationResult("nuts", summ, walk, 1, 30, 5.0).effective_samples()
    assert all(250 < v < 600 for v in ess_iid.values())
    assert all(v < 40 for v in ess_walk.values())
    # Pyro's estimate of a 5-draw chain can be negative (-39 for this one): read as 0
    short = {k: np.random.default_rng(0).normal(size=(3, 5))[2] for k in iid}
    ess_short = CalibrationResult("nuts", summ, short, 1, 30, 5.0).effective_samples()
    assert all(v == 0.0 for v in ess_short.values())


@pytest.mark.parametrize(
    "fn, kw, match",
    [
        ("svi", dict(lr=-0.05), "lr=-0.05"),
        ("svi", dict(lr=float("nan")), "lr=nan"),
        ("svi", dict(num_draws=0), "num_draws=0"),
        ("svi", dict(seed=-1), "seed=-1"),
        ("svi", dict(steps=True), "steps=True"),
        ("nuts", dict(num_samples=0), "num_samples=0"),
        ("nuts", dict(warmup_steps=-1), "warmup_steps=-1"),
        ("nuts", dict(max_tree_depth=0), "max_tree_depth=0"),
        ("nuts", dict(init={"lambda_b": 1.5}), r"init\['lambda_b'\]=1.5: expected .* \(0, 1\)"),
        ("nuts", dict(init={"lamda_b": 0.3}), r"init\['lamda_b'\]: unknown parameter"),
        ("nuts", dict(init={"target_noise_mm": 0.0}), r"init\['target_noise_mm'\]"),
        ("svi", dict(seed=2**32), r"seed=4294967296: expected an integer in \[0, 4294967295\]"),
        ("nuts", dict(seed=2**32), "seed=4294967296"),
        ("svi", dict(enumeration="Pyro"), "enumeration='Pyro'"),
    ],
)
def test_python_calibration_api_refuses_bad_arguments(tiny_log, fn, kw, match):
    """The functions check what the CLI checks (gradient ascent from a negative lr,
    a NUTS chain stuck at a start on the support's edge, a misspelt init key)."""
    trials = [responses_from_log(tiny_log)]
    f = cal.calibrate_svi if fn == "svi" else cal.calibrate_nuts
    with pytest.raises(ValueError, match=match):
        f(trials, **kw)


def test_cli_refuses_a_trial_directory_given_twice(tiny_log):
    """The same log twice pooled its responses twice ('from 2 trial(s)')."""
    with pytest.raises(ValueError, match="given twice"):
        cal.main([str(tiny_log), str(tiny_log)])
