"""sim2d — a pymunk mass-spring stand-in for the paper's SOFA scene (§VII).

A proxy organ (stomach) held by a grasper, a target organ (pancreas) tied to
it by breakable adhesion springs, and a rigid obstacle that blocks the target
in Blocked trials; as a Gymnasium env that also satisfies
:class:`cadet_ppl.plant.Plant`. ``import sim2d`` registers every shipped scene:
``sim2d/Pancreas-v0``, ``sim2d/PancreasHard-v0``, ``sim2d/PancreasWeak-v0`` and
``sim2d/Mesentery-v0``::

    env = gymnasium.make("sim2d/Pancreas-v0", mode="blocked")
    env = sim2d.make_env("pancreas", mode="coupled", seed=0)
"""

from __future__ import annotations

import gymnasium

from sim2d.env import (
    IndirectManipulationEnv,
    deformation_transmission_ratio,
    make_env,
    shape_error,
)
from sim2d.scenario import Scenario, load_scenario, scenario_names
from sim2d.trial import MODES, TrialSetup, sample_trial

__all__ = [
    "MODES",
    "IndirectManipulationEnv",
    "Scenario",
    "TrialSetup",
    "deformation_transmission_ratio",
    "load_scenario",
    "make_env",
    "sample_trial",
    "scenario_names",
    "shape_error",
]


def _env_id(name: str) -> str:
    """``pancreas_hard`` → ``sim2d/PancreasHard-v0``."""
    return "sim2d/" + "".join(part.capitalize() for part in name.split("_")) + "-v0"


for _name in scenario_names():  # every shipped scene
    _id = _env_id(_name)
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="sim2d.env:IndirectManipulationEnv",
            kwargs={"scenario": _name},
            max_episode_steps=600,
        )
