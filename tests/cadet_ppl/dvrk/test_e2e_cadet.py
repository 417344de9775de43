"""End to end over real UDP: CadetController → DvrkPlant → SocketStreamerBackend →
FakeSocketStreamer → sim2d pancreas scene (coupled) → features back → controller.

The lead's trial runner drives the DvrkPlant exactly as it drives sim2d. Checks
that the coupled mode is identified and that the target error falls.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from cadet_ppl.experiments import trial
from sim2d import make_env


def test_coupled_trial_over_the_fake_identifies_the_mode_and_reduces_the_error(
    rig: Any, h: Any
) -> None:
    scene = make_env(scenario="pancreas", mode="coupled", seed=0)
    # advertise the scene's own bound (|u|_inf <= u_max_mm) so the sim never clips
    safety = dataclasses.replace(h.SAFETY, max_increment_m=scene.u_max_mm * np.sqrt(2) / 1000)
    # the default settle tolerance (0.2 mm): each frame shows its command to within
    # it. (Before Broyden steps below 0.5 mm were skipped, the leftover lag motion
    # corrupted the proxy Jacobian and the trial never settled at this tolerance.)
    plant = h.make_plant(rig, scene, safety=safety, settle_tolerance_m=2e-4)
    assert plant.u_max_mm == pytest.approx(scene.u_max_mm)
    spec = trial.TrialSpec(scenario="pancreas", mode="coupled", seed=0, max_cycles=300)
    summary, _ = trial.run_trial(spec, plant=plant)
    assert summary["identified_mode"] == "coupled", summary
    assert summary["final_error_mm"] < 0.5 * summary["initial_error_mm"], summary
    assert summary["settled"], summary
    assert plant.safety.faults == [], plant.safety.faults
    h.assert_within_limits(rig.fake, safety)
