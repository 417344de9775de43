"""cadet_ppl — the CADeT method: SCM (Pyro), belief, Jacobian GP (GPyTorch),
probing, the Algorithm 1 controller, experiments, CLI and the dVRK adapter.

Public names are imported lazily so that ``import cadet_ppl`` (and the CLI's
``--help``) does not pay for torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "CadetConfig": "cadet_ppl.config",
    "load_config": "cadet_ppl.config",
    "Observation": "cadet_ppl.plant",
    "Plant": "cadet_ppl.plant",
    "ProxyResponse": "cadet_ppl.proxy_response",
    "fit_proxy_response": "cadet_ppl.proxy_response",
    "ModeBelief": "cadet_ppl.belief",
    "AdhesionJacobianGP": "cadet_ppl.jacobian_gp",
    "Prober": "cadet_ppl.probing",
    "CadetController": "cadet_ppl.controller",
    "Command": "cadet_ppl.controller",
    "load_trial": "cadet_ppl.trial_log",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cadet_ppl' has no attribute {name!r}")
