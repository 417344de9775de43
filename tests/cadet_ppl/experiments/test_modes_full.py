"""The full 150-trial `cadet eval modes` suite as a regression check (slow: `make test-slow`).

The numbers asserted are the issue's targets that sim2d meets (accuracy,
Blocked recall, extra probes); the fast suite runs a tiny version of the same
command (test_modes.py).
"""

import json

import pytest

from cadet_ppl.cli import main


@pytest.mark.slow
def test_default_suite_meets_identification_targets(tmp_path):
    out = tmp_path / "modes"
    argv = [
        "eval",
        "modes",
        "--policy",
        "eig",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0
    s = json.loads((out / "eig_lb0.4" / "summary.json").read_text())
    assert s["trials"] == 150
    assert s["accuracy"] >= 0.99
    assert s["blocked_recall"] >= 0.98
    assert s["probe_count"]["mean"] <= 7
