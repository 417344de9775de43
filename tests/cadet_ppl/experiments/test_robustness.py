"""`cadet eval robustness` (tiny), the contamination wrapper and re-identification timing."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sim2d", reason="sim2d (the pymunk plant) is not importable")

from cadet_ppl.config import CadetConfig  # noqa: E402
from cadet_ppl.experiments import robustness  # noqa: E402
from cadet_ppl.experiments.trial import TrialSpec, run_trial  # noqa: E402


def test_frozen_target_plant_fakes_the_first_m_responses():
    import sim2d

    plant = robustness.FrozenTargetPlant(sim2d.make_env("pancreas", seed=3), n=2)
    obs0, info0 = plant.reset_plant(3)
    p_ref = info0["target_features_true"]
    moved = []
    for k in range(4):
        obs, info = plant.apply(np.array([3.0, 0.0]))
        moved.append(np.abs(obs.target_features - p_ref).max())
        assert info["injected"] == (k < 2)
    assert moved[0] < 1.0 and moved[1] < 1.0  # noise only
    assert moved[2] > 2.0 and moved[3] > 2.0  # real tracking again
    assert plant.trial_summary()["seed"] == 3  # attributes pass through


def test_reidentified_after_is_exact():
    b = [[0, 1, 0]] * 3 + [[1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]]
    t = [0.1 * k for k in range(len(b))]
    assert robustness.reidentified_after(b, t, 2, 0) == pytest.approx(0.3)
    assert robustness.reidentified_after(b, t, 2, 2) is None


def test_tiny_robustness(tmp_path):
    argv = [
        "--trials",
        "1",
        "--max-cycles",
        "30",
        "--workers",
        "1",
        "--no-progress",
        "--figures",
        "--out",
        str(tmp_path),
    ]
    assert robustness.main(argv) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["contamination"]) == {"clean", "direct", "gated"}
    assert s["contamination"]["direct"]["error_curve"]["mean"]
    assert set(s["reachability"]) == {c for c, _, _ in robustness.REACH_CASES}
    assert set(s["switches"]) == {
        f"{kind}_{name}"
        for kind in ("adhesion_failure", "obstacle")
        for name in ("eps0", "eps0.02", "eps0_no_release")
    }
    assert s["switches"]["obstacle_eps0_no_release"]["release_motion_mm"] == 0.0
    assert s["persistent_block"]["cadet"]["trials"] == 1
    tb = s["transient_block"]
    ablations = {f"cadet_{v}" for v in robustness.VARIANTS if v != "full"}
    assert ablations <= set(tb) and {"cadet", "jacobian_based", "fem_based"} <= set(tb)
    assert {tb[k]["variant"] for k in ablations} == set(robustness.VARIANTS) - {"full"}
    assert tb["cadet"]["release_motion_mm"] == 1.8
    assert tb["cadet_no_release"]["release_motion_mm"] == 0.0
    assert tb["cadet"]["rechecks"] >= 0 and "cadet_no_recheck" in tb
    assert "| cadet_no_release | 0 | off |" in (tmp_path / "report.md").read_text()
    assert "paired_cadet_minus" not in tb["cadet"]
    assert tb["fem_based"]["paired_cadet_minus"]["average_dtr"]["n"] == 1
    text = (tmp_path / "report.md").read_text()
    assert "Reachability" in text and "contamination" in text
    assert "approach DTR" in text and "| cadet_hard_mode_mpc | 0 | 1.8 |" in text
    if importlib.util.find_spec("matplotlib"):
        assert (tmp_path / "fig_gp_contamination.png").is_file()


def test_persistent_block_cadet_stops_pushing(tmp_path):
    """Blocked trial: once Blocked is identified, CADeT's belief-weighted gain stops
    the push; the baselines (and CADeT without mode conditioning) keep compressing."""
    argv = ["--part", "persistent_block", "--trials", "1", "--max-cycles", "60"]
    argv += ["--workers", "1", "--no-progress", "--out", str(tmp_path)]
    assert robustness.main(argv) == 0
    s = json.loads((tmp_path / "summary.json").read_text())["persistent_block"]
    assert set(s) == {
        "cadet",
        "cadet_no_mode_conditioning",
        "cadet_hard_mode_mpc",
        "jacobian_based",
        "online_gpr",
        "gp_wrm",
        "fem_based",
    }
    ours = s["cadet"]
    assert ours["engaged"] == 1.0 and ours["identified"] == 1.0
    assert ours["final_force_x_cadet"] == ours["peak_force_x_cadet"] == 1.0
    for name in ("cadet_no_mode_conditioning", "jacobian_based", "fem_based"):
        assert s[name]["peak_force_x_cadet"] > 2.0
        assert s[name]["engaged_travel_mm"]["mean"] > 3 * ours["engaged_travel_mm"]["mean"] + 10
    assert s["jacobian_based"]["identified"] is None
    assert "persistent block" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize(
    "argv",
    [
        ["--transition-epsilon", "0"],
        ["--failure-time", "-1"],
        ["--part", "nope"],
        ["--release-time", "1.0"],  # before the obstacle appears (1.2 s)
    ],
)
def test_bad_input_writes_nothing(tmp_path, argv):
    out = tmp_path / "out"
    with pytest.raises((ValueError, SystemExit)):
        robustness.main(argv + ["--out", str(out), "--no-progress"])
    assert not out.exists()


def test_excitation_probes_teach_a_rank_deficient_coupling():
    """GP contamination (tuning seed): the gate admitted one (d, −d) probe pair, so the
    learnt coupling moves the target along one direction only. Excitation probes
    (the default) teach the other; Algorithm 1 (excite_coupling=False) makes none."""
    from cadet_ppl.config import CadetConfig
    from cadet_ppl.experiments.robustness import WRAPPER
    from cadet_ppl.experiments.suite import run_spec
    from cadet_ppl.experiments.trial import TrialSpec

    def trial(**cfg):
        spec = TrialSpec(
            mode="coupled",
            seed=11012,
            config=CadetConfig(planner="osqp", **cfg),
            plant_wrapper=WRAPPER,
            max_cycles=120,
        )
        return run_spec(spec)

    excited = trial()
    assert excited["success"] and excited["excitation_probes"] >= 2
    assert trial(excite_coupling=False)["excitation_probes"] == 0


def test_release_test_resumes_after_an_obstacle_release():
    """Transient block, one tuning seed: without the release test the confident
    Blocked belief stops the MPC and the released target stays short of p_d; with
    it the target's own motion at the release reopens the belief, a probe finds
    it coupled again, and the task ends inside ε_p."""
    over = {"obstacle_appear_time_s": 1.2, "obstacle_release_time_s": 4.0}

    def trial(**cfg):
        spec = TrialSpec(
            scenario="pancreas",
            seed=11000,
            config=CadetConfig(**cfg),
            max_cycles=120,
            scenario_overrides=over,
            early_stop=False,
        )
        return run_trial(spec)[0]

    paper = trial(release_motion_mm=0.0)
    assert paper["engaged_cycles"] > 0 and paper["release_resets"] == 0
    assert not paper["success"] and paper["final_error_mm"] > 5.0
    ours = trial()
    assert ours["release_resets"] == 1 and ours["probes"] >= 1
    assert ours["success"] and ours["final_error_mm"] < 5.0


def test_release_test_runs_inside_eps_p():
    """Transient block, one tuning seed whose released target springs back to within
    ε_p of p_d: the release test still reopens the belief there (it is not settled),
    and the MPC finishes the task instead of settling where the spring-back left it."""
    spec = TrialSpec(
        scenario="pancreas",
        seed=11001,
        config=CadetConfig(),
        max_cycles=80,
        scenario_overrides={"obstacle_appear_time_s": 1.2, "obstacle_release_time_s": 4.0},
        early_stop=False,
    )
    summary, rec = run_trial(spec)
    cols = rec.columns()
    assert summary["release_resets"] == 1 and summary["probes"] >= 1
    t = np.asarray(cols["t"])
    err = np.asarray(cols["error"])
    released = t > 4.0
    assert err[released][0] <= spec.config.settle_error_mm  # inside ε_p at the release
    assert summary["success"] and summary["final_error_mm"] < 1.0


def test_no_release_rows_only_where_the_base_runs_the_test(tmp_path):
    """With the release test already off (the paper's file), the no-release row
    and condition would repeat the base configuration: they are left out."""
    paper = Path(__file__).resolve().parents[3] / "examples" / "paper.toml"
    argv = ["--part", "transient_block", "switches", "--trials", "1", "--max-cycles", "15"]
    argv += ["--config", str(paper), "--workers", "1", "--no-progress", "--out", str(tmp_path)]
    assert robustness.main(argv) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert "cadet_no_release" not in s["transient_block"]
    assert "cadet_no_recheck" not in s["transient_block"]  # paper.toml: recheck_cycles = 0
    assert s["transient_block"]["cadet"]["release_motion_mm"] == 0.0
    assert not any(k.endswith("_no_release") for k in s["switches"])
    assert "| cadet | 0 | off |" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("variant", ["full", "direct_gp_update"])
def test_contaminated_responses_are_misclassified_as_coupled(variant, monkeypatch):
    """§VII-D: the M frozen-target responses reach the gate labelled Coupled (b1 = 1),
    so the gated controller keeps them out only by its N_GP-in-a-row rule, and
    direct updating admits them; the belief itself is left alone."""
    from cadet_ppl.config import CadetConfig
    from cadet_ppl.experiments.robustness import N_CONTAMINATED, WRAPPER
    from cadet_ppl.experiments.trial import make_controller, make_plant
    from cadet_ppl.jacobian_gp import CoupledGate

    seen: list[tuple[float, bool]] = []
    real = CoupledGate.update

    def spy(self, b1):
        opened = real(self, b1)
        seen.append((float(b1), opened))
        return opened

    monkeypatch.setattr(CoupledGate, "update", spy)
    config = CadetConfig(
        planner="osqp", variant=variant, mislabel_first_gate_updates=N_CONTAMINATED
    )
    spec = TrialSpec(mode="coupled", seed=11000, config=config, plant_wrapper=WRAPPER)
    plant = make_plant(spec)
    obs, _ = plant.reset_plant(spec.seed)
    ctrl = make_controller(spec, plant, obs)
    admitted: list[int] = []
    add_pair = ctrl.gp.add_pair
    ctrl.gp.add_pair = lambda *a: admitted.append(len(seen) - 1) or add_pair(*a)
    for _ in range(config.n_initial_probes + 1):  # the buffer is judged at the N_0-th response
        obs, _ = plant.apply(ctrl.step(obs).u)
    assert len(seen) >= config.n_initial_probes
    injected = seen[:N_CONTAMINATED]
    assert all(b1 == 1.0 and not opened for b1, opened in injected)  # 4 < N_GP = 5
    if variant == "full":
        assert admitted == [i for i, (_, opened) in enumerate(seen) if opened]
        assert admitted[0] >= N_CONTAMINATED
    else:  # direct updating: every judged response is admitted, the injected ones too
        assert admitted == list(range(len(seen)))


def test_reachability_rows_sit_beside_the_matching_paper_cases():
    """sim2d's Blocked obstacle holds the target short of p_d for the whole trial: it
    is the paper's constrained Blocked case (Mesentery e2, 50.2 → 34.1 mm), not its
    Blocked cases that reached p_d; obstacle plus unreachable shape has no paper case."""
    ms = {"mean": 10.0, "sd": 1.0, "n": 2}
    row = {"trials": 2, "identified": 1.0, "initial_error_mm": ms, "final_error_mm": ms}
    summary = {
        "reachability": {
            case: dict(row, mode=mode, reachable=ok) for case, mode, ok in robustness.REACH_CASES
        }
    }
    lines = {ln.split(" | ")[0][2:]: ln for ln in robustness.report(summary).splitlines()}
    assert "beyond the obstacle |" in lines["blocked"]
    assert lines["blocked"].endswith("| 50.2–50.2 | 34.1–34.1 |")
    assert lines["blocked_unreachable"].endswith("| – | – |")
    assert lines["coupled_unreachable"].endswith("| 37.8–57.1 | 16.5–32.5 |")
    assert lines["coupled"].endswith("| 36.8–45.3 | 2.1–2.7 |")
    assert lines["decoupled"].endswith("| 39.8–52.1 | 36.6–53.5 |")


def test_contamination_conditions_carry_the_misclassification(monkeypatch):
    """`contamination()` gives direct and gated the fault (M mislabelled gate updates)
    and the frozen-target plant; clean has neither."""
    import argparse

    from cadet_ppl.experiments.robustness import N_CONTAMINATED, contamination

    seen = {}

    def fake(specs, out=None, tag="", **kw):
        seen[tag] = specs
        return []

    monkeypatch.setattr(robustness, "run_suite", fake)
    monkeypatch.setattr(robustness, "task_metrics", lambda res, eps: {})
    monkeypatch.setattr(robustness, "mean_curve", lambda res, key: {})
    args = argparse.Namespace(
        scenario="pancreas",
        trials=2,
        seed_offset=0,
        max_cycles=30,
        workers=1,
        executor="local",
        ray_address=None,
        progress=False,
        linger=0.0,
    )
    monkeypatch.setattr(robustness, "suite_kwargs", lambda a: {})
    contamination(args, CadetConfig(), Path("/nonexistent"))
    clean, direct, gated = (seen[f"contamination_{n}"] for n in ("clean", "direct", "gated"))
    assert all(s.config.mislabel_first_gate_updates == 0 and not s.plant_wrapper for s in clean)
    for specs, variant in ((direct, "direct_gp_update"), (gated, "full")):
        assert all(s.config.mislabel_first_gate_updates == N_CONTAMINATED for s in specs)
        assert all(s.config.variant == variant and s.plant_wrapper for s in specs)
