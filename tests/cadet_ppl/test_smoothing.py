"""Offline mode smoothing: forward–backward exactness, Pyro agreement, switch detection, CLI."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cadet_ppl import hmm, smoothing
from cadet_ppl.likelihood import CompiledLikelihood
from cadet_ppl.proxy_response import fit_proxy_response
from cadet_ppl.synthetic import SyntheticTrialSpec, write_trial
from cadet_ppl.trial_log import TrialRecorder, load_trial


@pytest.fixture(scope="module")
def switch_log(tmp_path_factory):
    """Coupled -> Decoupled -> Blocked with small task commands (weak per-cycle evidence)."""
    spec = SyntheticTrialSpec(n_cycles=70, schedule=((0, 1), (25, 0), (45, 2)), task_mm=1.0, seed=2)
    return write_trial(tmp_path_factory.mktemp("switch"), spec)


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    spec = SyntheticTrialSpec(n_cycles=16, schedule=((0, 1), (12, 2)), seed=3)
    return write_trial(tmp_path_factory.mktemp("tiny"), spec)


def brute_force(log_em: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Smoothed and filtered marginals and log p(Y) by summing over all 3^T paths."""
    T = log_em.shape[0]
    trans = hmm.transition_matrix(eps).numpy()
    paths = np.array(list(itertools.product(range(3), repeat=T)))
    w = np.full(len(paths), 1.0 / 3.0)
    for t in range(T):
        w = w * np.exp(log_em[t, paths[:, t]])
        if t:
            w = w * trans[paths[:, t - 1], paths[:, t]]
    smooth = np.stack([[w[paths[:, t] == k].sum() for k in range(3)] for t in range(T)])
    filt = np.empty((T, 3))
    for t in range(T):
        sub = {}
        for p in itertools.product(range(3), repeat=t + 1):
            v = 1.0 / 3.0
            for s in range(t + 1):
                v *= np.exp(log_em[s, p[s]]) * (trans[p[s - 1], p[s]] if s else 1.0)
            sub[p[-1]] = sub.get(p[-1], 0.0) + v
        filt[t] = [sub[k] for k in range(3)]
    return smooth / w.sum(), filt / filt.sum(1, keepdims=True), float(np.log(w.sum()))


def test_forward_backward_matches_brute_force_enumeration():
    rng = np.random.default_rng(0)
    log_em = rng.normal(scale=2.0, size=(5, 3))
    post = hmm.forward_backward(log_em, 0.1)
    smooth, filt, logz = brute_force(log_em, 0.1)
    np.testing.assert_allclose(post.smoothed, smooth, rtol=0, atol=1e-12)
    np.testing.assert_allclose(post.filtered, filt, rtol=0, atol=1e-12)
    assert post.log_marginal == pytest.approx(logz, abs=1e-12)
    lm = hmm.log_marginal(torch.as_tensor(log_em), torch.tensor(0.1, dtype=torch.float64))
    assert float(lm) == pytest.approx(logz, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 30), st.floats(1e-4, 0.49), st.integers(0, 2**31 - 1))
def test_marginals_are_probabilities(T, eps, seed):
    log_em = np.random.default_rng(seed).normal(scale=50.0, size=(T, 3))
    post = hmm.forward_backward(log_em, eps)
    for a in (post.smoothed, post.filtered):
        assert np.all(np.isfinite(a)) and np.all(a >= 0)
        np.testing.assert_allclose(a.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(post.smoothed[-1], post.filtered[-1], atol=1e-12)


def test_responses_align_with_log_and_fit_pn_like_controller(tiny_log):
    log = load_trial(tiny_log)
    r = hmm.responses_from_log(log)
    g, p, u = log["g"], log["p"], log["u"]
    assert len(r) == len(log) - 1
    np.testing.assert_array_equal(r.dg, g[1:] - g[:-1])
    np.testing.assert_array_equal(r.dp, p[1:] - p[:-1])
    np.testing.assert_array_equal(r.u, u[:-1])
    ref = fit_proxy_response(u[:10], (g[1:] - g[:-1])[:10], 0.4)
    np.testing.assert_array_equal(r.proxy.A_n, ref.A_n)
    np.testing.assert_array_equal(r.proxy.Sigma_n, ref.Sigma_n)
    np.testing.assert_array_equal(r.filter_belief[9:], log["belief"][10:])
    assert np.all(np.isnan(r.filter_belief[:9])) and not r.filter_valid[:9].any()


def test_responses_fit_pn_with_the_logs_sigma_n_settings(tiny_log, tmp_path):
    """The log's sigma_n_* settings were ignored: offline P_n had another Σ_n than
    the controller's for a non-default config."""
    import shutil

    d = tmp_path / "log"
    shutil.copytree(tiny_log, d)
    summary = json.loads((d / "summary.json").read_text())
    summary.setdefault("config", {}).update(
        sigma_n_shrinkage="none", sigma_n_unbiased=True, sigma_n_floor_mm2=0.02
    )
    (d / "summary.json").write_text(json.dumps(summary))
    log = load_trial(d)
    r = hmm.responses_from_log(log)
    g, u = log["g"], log["u"]
    ref = fit_proxy_response(
        u[:10], (g[1:] - g[:-1])[:10], 0.4, shrinkage=0.0, unbiased=True, variance_floor=0.02
    )
    np.testing.assert_array_equal(r.proxy.Sigma_n, ref.Sigma_n)
    summary["config"]["sigma_n_shrinkage"] = "oas"
    (d / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ValueError, match="sigma_n_shrinkage='oas'"):
        hmm.responses_from_log(d)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(target_noise_mm=0.0), "target_noise_mm=0.0"),
        (dict(target_noise_mm=-0.3), "target_noise_mm=-0.3"),
        (dict(lambda_b=float("nan")), "lambda_b=nan"),
        (dict(n_initial=10.7), "n_initial=10.7"),
    ],
)
def test_responses_refuse_bad_explicit_arguments(tiny_log, kw, match):
    with pytest.raises(ValueError, match=match):
        hmm.responses_from_log(tiny_log, **kw)


def test_a_short_first_run_is_merged_like_any_other():
    """min_run applied to every run but the first: a 2-cycle run at the start was a change."""
    modes = np.array([0, 0] + [1] * 10 + [2] * 2 + [1] * 5)
    assert smoothing._segments(modes, 3) == [(0, 19, 1)]
    assert smoothing._segments(np.array([0, 0, 1, 1]), 3) == [(0, 4, 0)]  # both short
    assert smoothing._segments(np.array([0, 0]), 3) == [(0, 2, 0)]


def test_emissions_match_compiled_likelihood(tiny_log):
    r = hmm.responses_from_log(tiny_log)
    le = hmm.emission_log_likelihoods(r, 0.35, 0.4).numpy()
    cl = CompiledLikelihood(r.proxy.with_lambda_b(0.35), np.eye(r.n_p) * 0.4**2)
    ref = np.array(
        [cl.log_likelihoods(r.u[t], r.dg[t], r.dp[t], r.mu_J, r.var_J) for t in range(len(r))]
    )
    np.testing.assert_allclose(le, ref, rtol=0, atol=1e-9)


def test_compiled_emissions_match_scm_factors(switch_log):
    r = hmm.responses_from_log(switch_log)
    lam = torch.tensor(0.27, dtype=torch.float64)
    s = torch.tensor(0.45, dtype=torch.float64)
    np.testing.assert_allclose(
        hmm.EmissionModel(r)(lam, s).numpy(),
        hmm.emission_log_likelihoods(r, lam, s).numpy(),
        rtol=0,
        atol=1e-10,
    )


def test_forward_backward_matches_pyro_enumeration(tiny_log):
    """TraceEnum_ELBO.compute_marginals on the pyro.markov model == torch forward–backward."""
    r = hmm.responses_from_log(tiny_log)
    post = hmm.forward_backward(hmm.emission_log_likelihoods(r, 0.4, 0.3), 0.05)
    pyro_marg = hmm.pyro_smoothed_marginals(r, 0.4, 0.3, 0.05)
    np.testing.assert_allclose(pyro_marg, post.smoothed, rtol=0, atol=1e-9)


def test_offline_coupling_recovers_true_jacobian(switch_log):
    r = hmm.responses_from_log(switch_log)
    J = np.array(json.loads((switch_log / "summary.json").read_text())["truth"]["J"])
    # Δg spans only range(A_n) (m < n_g): J is identified on it, so compare predictions
    coupled = r.true_mode == 1
    pred, true = r.dg[coupled] @ r.mu_J.T, r.dg[coupled] @ J.T
    assert np.linalg.norm(pred - true) < 0.1 * np.linalg.norm(true)
    assert np.all(r.var_J >= hmm.COUPLING_VAR_FLOOR)


def test_smoothing_detects_switches_no_later_than_filter(switch_log):
    res = smoothing.smooth_trial(switch_log)
    assert res.reference == "true_mode"
    assert [(c.cycle, c.to_mode) for c in res.changes] == [(25, 0), (45, 2)]
    for c in res.changes:
        assert c.smoothed_cycle is not None and abs(c.smoothed_cycle - c.cycle) <= 1
        assert c.filter_cycle is None or c.lead >= 0
    assert sum(c.lead or 0 for c in res.changes) > 0  # strictly earlier at least once
    d = res.to_dict()
    assert d["accuracy"]["smoothed"] >= d["accuracy"]["online_filter"]
    assert len(d["smoothed"]) == len(res.responses)


def test_detection_cycle_rule():
    m = np.array([1, 1, 2, 1, 2, 2, 2])
    assert smoothing.detection_cycle(m, 2, 0, 7) == 4
    assert smoothing.detection_cycle(m, 1, 0, 3) is None
    assert smoothing.detection_cycle(m, 1, 0, 4) == 3
    assert smoothing.detection_cycle(m, 2, 5, 7) == 5


def test_without_ground_truth_changes_come_from_smoothed_map(tmp_path, switch_log):
    log = load_trial(switch_log)
    log.columns.pop("true_mode")
    res = smoothing.smooth_trial(log)
    assert res.reference == "smoothed"
    assert [c.to_mode for c in res.changes] == [0, 2]


def test_cli_writes_json(tmp_path, tiny_log, capsys):
    out = tmp_path / "s.json"
    assert smoothing.main([str(tiny_log), "--out", str(out), "--switch-prob", "0.05"]) == 0
    d = json.loads(out.read_text())
    assert d["switch_prob"] == 0.05 and len(d["smoothed"]) == 15
    assert "mode changes" in capsys.readouterr().out


def _short_log(path, n):
    rec = TrialRecorder()
    for t in range(n):
        rec.append(
            t=0.1 * t,
            g=np.zeros(4) + t,
            p=np.zeros(2),
            u=np.ones(2),
            kind=0,
            belief=np.full(3, 1 / 3),
            entropy=1.0,
            error=1.0,
        )
    return rec.write(path, {})


def _edited(tmp_path, tiny_log, column, value):
    log = load_trial(tiny_log)
    rec = TrialRecorder()
    for i in range(len(log)):
        row = {k: v[i] for k, v in log.columns.items()}
        row[column] = value(i, row[column])
        rec.append(**row)
    return rec.write(tmp_path / f"edit_{column}", log.summary)


@pytest.mark.parametrize(
    "case",
    [
        "missing",
        "empty",
        "short",
        "not_probes",
        "true_mode",
        "zero_width",
        "n_initial",
        "config",
        "config_object",
        "config_nan",
        "kind_nan",
    ],
)
def test_bad_input_raises_and_writes_nothing(tmp_path, tiny_log, case):
    out = tmp_path / "o.json"
    if case == "true_mode":
        d = _edited(tmp_path, tiny_log, "true_mode", lambda i, v: 7 if i == 5 else v)
        match = "column 'true_mode'"
    elif case == "zero_width":
        d, match = _edited(tmp_path, tiny_log, "p", lambda i, v: np.zeros(0)), "column 'p'"
    elif case == "n_initial":
        with pytest.raises(ValueError, match="n_initial=1: expected N_0 >= 2·m"):
            smoothing.main([str(tiny_log), "--n-initial", "1", "--out", str(out)])
        assert not out.exists()
        return
    elif case.startswith("config"):
        log = load_trial(tiny_log)
        d = _edited(tmp_path, tiny_log, "kind", lambda i, v: v)
        summary = dict(log.summary, config=dict(log.summary.get("config") or {}))
        if case == "config":
            summary["config"]["n_initial_probes"] = "ten"
            match = "config.n_initial_probes='ten': expected an integer"
        elif case == "config_nan":
            summary["config"]["lambda_b"] = float("nan")
            match = "config.lambda_b=nan: expected a finite number"
        else:
            summary["config"] = "x"
            match = "config: expected an object"
        (d / "summary.json").write_text(__import__("json").dumps(summary))
    elif case == "kind_nan":
        d = _edited(tmp_path, tiny_log, "kind", lambda i, v: np.nan if i == 12 else float(v))
        match = "column 'kind': expected integer codes"
    elif case == "missing":
        d, match = tmp_path / "nope", "no such trial directory"
    elif case == "empty":
        (tmp_path / "empty").mkdir()
        d, match = tmp_path / "empty", "not a trial directory"
    elif case == "short":
        d, match = _short_log(tmp_path / "short", 8), "too few cycles"
    else:
        log = load_trial(tiny_log)
        rec = TrialRecorder()
        for i in range(len(log)):
            row = {k: v[i] for k, v in log.columns.items()}
            row["kind"] = 1
            rec.append(**row)
        d, match = rec.write(tmp_path / "np", log.summary), "not all finite probe"
    with pytest.raises(ValueError, match=match):
        smoothing.main([str(d), "--out", str(out)])
    assert not out.exists() and not list(tmp_path.glob(".o.json*"))


def test_cli_dispatch_exit_code_2(tmp_path, capsys):
    from cadet_ppl import cli

    assert cli.main(["smooth", str(tmp_path / "missing")]) == 2
    assert "no such trial directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="switch_prob"):
        smoothing.smooth_trial(tmp_path, switch_prob=0.0)


def test_out_is_checked_before_smoothing(tmp_path, tiny_log, monkeypatch):
    monkeypatch.setattr(smoothing, "smooth_trial", lambda *a, **k: pytest.fail("smoothed"))
    for out in (str(tmp_path), ""):
        with pytest.raises(ValueError, match="--out"):
            smoothing.main([str(tiny_log), "--out", out])
    for bad in ("0", "inf", "nan"):
        with pytest.raises(ValueError, match="--noise-mm"):
            smoothing.main([str(tiny_log), "--noise-mm", bad])


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((6, 3)), 1.5), r"switch_prob=1.5: expected a number in \[0, 1\]"),
        ((np.zeros((6, 3)), -0.1), "switch_prob=-0.1"),
        ((np.zeros((6, 3)), float("nan")), "switch_prob=nan"),
        ((np.full((4, 3), np.nan), 0.1), "log_emission: .* with NaN"),
        ((np.zeros((0, 3)), 0.1), r"log_emission: .*\(0, 3\)"),
        ((np.zeros((4, 2)), 0.1), r"log_emission: .*\(4, 2\)"),
        ((np.zeros((3, 3)), 0.1, np.zeros(3)), "log_init: expected"),
    ],
)
def test_hmm_public_functions_refuse_bad_arguments(args, match):
    """forward_backward and log_marginal returned all-NaN marginals for ε = 1.5."""
    with pytest.raises(ValueError, match=match):
        hmm.forward_backward(*args)
    with pytest.raises(ValueError, match=match):
        hmm.log_marginal(torch.as_tensor(args[0]), *args[1:])


def test_hmm_accepts_a_normalised_init_and_the_ends_of_epsilon():
    post = hmm.forward_backward(np.zeros((3, 3)), 0.1, np.log([0.2, 0.3, 0.5]))
    np.testing.assert_allclose(post.smoothed[0], [0.2, 0.3, 0.5], rtol=1e-12)
    for eps in (0.0, 1.0):
        assert np.isfinite(float(hmm.log_marginal(torch.zeros(4, 3, dtype=torch.float64), eps)))


def test_unknown_ground_truth_rows_are_accepted(tmp_path, tiny_log):
    """true_mode = -1 (a plant that reports no mode; the log format allows it) was
    refused, which left the smoother's no-ground-truth path unreachable."""
    for name, edit in (
        ("all", lambda i, v: -1),
        ("some", lambda i, v: -1 if i % 3 == 0 else v),
    ):
        d = _edited(tmp_path / name, tiny_log, "true_mode", edit)
        post = smoothing.smooth_trial(d)
        assert np.all(np.isfinite(post.smoothed))


def test_a_zero_logged_noise_and_unphysical_features_are_handled_in_one_line(tmp_path, tiny_log):
    import json

    log = load_trial(tiny_log)
    d = _edited(tmp_path, tiny_log, "kind", lambda i, v: v)
    summary = dict(log.summary, config=dict(log.summary.get("config") or {}, target_noise_mm=0))
    (d / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(
        ValueError, match=r"config\.target_noise_mm=0: expected a finite number > 0"
    ):
        smoothing.smooth_trial(d)
    # features of 1e200 (the controller holds on them) are skipped, not a torch dump
    n0 = 10
    huge = _edited(tmp_path / "huge", tiny_log, "g", lambda i, v: v + 1e200 if i > n0 + 1 else v)
    post = smoothing.smooth_trial(huge)
    assert np.all(np.isfinite(post.smoothed))
