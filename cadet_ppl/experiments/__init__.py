"""Experiments: the trial runner, suites, executors and reports (§VII)."""
