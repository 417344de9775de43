"""Fixtures for the viz tests: synthetic trial directories and viewers bound to 127.0.0.1."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")


@pytest.fixture(scope="session")
def trial_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from viz.synthetic import write_synthetic_trial

    return write_synthetic_trial(tmp_path_factory.mktemp("trial") / "t0", n=60, seed=3)


@pytest.fixture
def live_viewer() -> Iterator[object]:
    from viz.viewer import LocalLiveViewer

    v = LocalLiveViewer(
        host="127.0.0.1",
        port=0,
        scenarios=("synthetic", "other"),
        policies=("cadet", "none"),
        verbose=False,
    )
    try:
        yield v
    finally:
        v.close()
