"""viz: the browser viewer (live and replay, on viser) and the paper's matplotlib figures.

Public surface:

- :class:`LiveViewer` — serve a trial while it runs (``publish(frame)`` per cycle,
  ``on_restart(cb)``, ``close()``), drawing in a child process;
  :class:`LocalLiveViewer` — the same in-process; :class:`ReplayViewer` — play a trial dir.
- :mod:`viz.cli` — ``cadet view DIR`` (``main(argv) -> int``).
- :mod:`viz.figures` — ``plot_belief_error``, ``plot_entropy_modes``, ``plot_confusion``,
  ``plot_simplex_trajectories``, ``plot_dtr``, ``plot_gp_contamination``,
  ``plot_lambda_sensitivity``, ``lambda_sensitivity_table``, ``figures_from_trial``.
- :func:`adapt_scene` / :class:`SceneDrawing` — a plant's scene snapshot as drawing primitives.

Imports are lazy: ``import viz`` loads neither viser nor matplotlib.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "LiveViewer": "viz.live",
    "LocalLiveViewer": "viz.viewer",
    "ReplayViewer": "viz.viewer",
    "adapt_scene": "viz.scene_adapter",
    "SceneDrawing": "viz.scene_adapter",
    "snapshot_from_log": "viz.scene_adapter",
    "plot_belief_error": "viz.figures",
    "plot_entropy_modes": "viz.figures",
    "plot_confusion": "viz.figures",
    "plot_simplex_trajectories": "viz.figures",
    "plot_dtr": "viz.figures",
    "plot_gp_contamination": "viz.figures",
    "plot_lambda_sensitivity": "viz.figures",
    "lambda_sensitivity_table": "viz.figures",
    "figures_from_trial": "viz.figures",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'viz' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
