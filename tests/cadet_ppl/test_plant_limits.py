"""The controllers plan inside the plant's own limits, and the GP prior scale option."""

from __future__ import annotations

import numpy as np
import pytest

from cadet_ppl.config import CadetConfig
from cadet_ppl.controller import task_workspace
from cadet_ppl.experiments.trial import (
    TrialSpec,
    make_controller,
    make_plant,
    run_trial,
    warn_narrow_workspace,
)
from cadet_ppl.jacobian_gp import DEFAULT_OUTPUTSCALE


def test_task_workspace_is_the_smaller_box() -> None:
    cfg = CadetConfig()
    assert task_workspace(cfg, None) == cfg.workspace_mm
    assert task_workspace(cfg, 25.0) == 25.0
    assert task_workspace(cfg, 200.0) == cfg.workspace_mm  # a plant box never widens it
    assert task_workspace(CadetConfig(workspace_mm=200.0), 150.0) == 150.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="workspace_mm"):
            task_workspace(cfg, bad)


@pytest.mark.parametrize("controller", ["cadet", "jacobian_based"])
def test_a_narrow_scene_box_bounds_every_command(controller: str) -> None:
    spec = TrialSpec(
        scenario="pancreas",
        seed=10003,
        controller=controller,
        max_cycles=60,
        early_stop=False,
        scenario_overrides={"grasper__workspace_mm": 12.0},
    )
    _, rec = run_trial(spec)
    plant = make_plant(spec)
    obs, _ = plant.reset_plant(spec.seed)
    assert make_controller(spec, plant, obs).workspace == 12.0
    u = np.asarray(rec.columns()["u"])
    offsets = np.cumsum(u, axis=0)
    assert np.all(np.abs(offsets) <= 12.0 + 1e-6), np.abs(offsets).max()


def test_gp_outputscale_reaches_the_gp_and_is_checked() -> None:
    assert CadetConfig().gp_outputscale == DEFAULT_OUTPUTSCALE
    assert CadetConfig.paper().gp_outputscale == DEFAULT_OUTPUTSCALE
    spec = TrialSpec(config=CadetConfig(gp_outputscale=0.01), seed=10000)
    plant = make_plant(spec)
    obs, _ = plant.reset_plant(spec.seed)
    ctrl = make_controller(spec, plant, obs)
    assert ctrl.gp.hyperparameters.outputscale == 0.01
    _, var = ctrl.gp.predict(np.asarray(obs.proxy_features))
    assert np.allclose(var, 0.01)  # the prior variance before any data
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="CadetConfig.gp_outputscale"):
            CadetConfig(gp_outputscale=bad)


def test_the_weak_scene_needs_its_controller_file() -> None:
    """pancreas_weak: the default ±40 mm box stalls; a wide box alone misses a weak coupling.

    Density 0.2 (DTR ≈ 0.06), tuning seed 11000: with only the workspace widened
    the per-cycle evidence calls the trial Decoupled and stops; the example file's
    pooled, sequential evidence (R from the probes, s² = 0.01) finds the coupling.
    """
    from pathlib import Path

    from cadet_ppl.config import load_config

    path = Path(__file__).resolve().parents[2] / "examples" / "pancreas_weak.toml"
    cfg = load_config(path)
    assert cfg.workspace_mm == 200.0 and cfg.gp_outputscale == 0.01
    assert cfg.coupled_evidence == "sequential" and cfg.initial_evidence == "pooled"
    done = {}
    for name, c in (
        ("example", cfg),
        ("wide box only", CadetConfig(workspace_mm=200.0)),
        ("default", CadetConfig()),
    ):
        spec = TrialSpec(
            scenario="pancreas_weak",
            seed=11000,
            config=c,
            scenario_overrides={"adhesion_density": 0.2},
        )
        done[name], _ = run_trial(spec)
    assert done["example"]["success"] and done["example"]["identified_mode"] == "coupled"
    for name in ("wide box only", "default"):
        assert not done[name]["success"] and done[name]["final_error_mm"] > 5.0, name
    assert done["wide box only"]["identified_mode"] == "decoupled"


def test_a_narrow_controller_box_is_pointed_out(capsys: pytest.CaptureFixture[str]) -> None:
    note = warn_narrow_workspace(CadetConfig(), "pancreas_weak")
    assert note is not None and "examples/pancreas_weak.toml" in note
    assert "workspace_mm" in capsys.readouterr().err
    assert warn_narrow_workspace(CadetConfig(workspace_mm=200.0), "pancreas_weak") is None
    assert warn_narrow_workspace(CadetConfig(), "pancreas") is None
    assert capsys.readouterr().err == ""
