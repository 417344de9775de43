"""Running many trials: executors, progress, resume, per-trial files.

Every suite is a list of :class:`~cadet_ppl.experiments.trial.TrialSpec`. Each
finished trial is written to ``DIR/trials/<key>.json`` (summary + curves); a
rerun skips trials whose file exists and records the same controller
configuration, cycle limit and stopping rule (:func:`run_record`) and file
version (:data:`TRIAL_SCHEMA`), so an interrupted suite resumes (any other file
is rerun and overwritten). Results
come back in spec order, so they are identical whatever the executor
(``local`` process pool or ``ray``) and the worker count: each trial depends on
its spec (and so its seed) alone.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cadet_ppl.experiments.trial import TrialSpec, config_record, dtr_responses

CURVE_COLUMNS = ("t", "entropy", "error", "dtr", "kind", "engaged")
TRIAL_SCHEMA = 3
"""Version of a trial file's contents; a file of another version is rerun (2 added
``approach_dtr`` and the ``task_dtr`` curve, 3 the ``run`` record)."""


def run_record(spec: TrialSpec) -> dict[str, Any]:
    """How long a trial may run (neither is in its key or its config record)."""
    return {"max_cycles": spec.max_cycles or spec.config.max_cycles, "early_stop": spec.early_stop}


def run_spec(spec: TrialSpec) -> dict[str, Any]:
    """Run one trial in this process; return its summary with compact curves."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from cadet_ppl.experiments.trial import run_trial

    summary, rec = run_trial(spec)
    cols = rec.columns()
    summary["curves"] = {k: cols[k].tolist() for k in CURVE_COLUMNS}
    summary["curves"]["belief"] = cols["belief"].tolist()
    # α_t where the average DTR counts it, None elsewhere (Fig. dtr's data)
    task, _, _ = dtr_responses(cols, spec.config)
    summary["curves"]["task_dtr"] = [
        float(a) if keep else None for a, keep in zip(cols["dtr"], task, strict=True)
    ]
    summary["schema"] = TRIAL_SCHEMA
    summary["run"] = run_record(spec)
    summary.pop("wall_time_s_excluded", None)
    return summary


def _trial_path(out: Path | None, spec: TrialSpec, tag: str) -> Path | None:
    if out is None:
        return None
    return out / "trials" / tag / f"{spec.key()}.json"


def _recorded(spec: TrialSpec) -> Any:
    """``spec``'s configuration as it reads back from a trial file (JSON round trip)."""
    return json.loads(json.dumps(config_record(spec.config)))


def _save(path: Path | None, result: dict[str, Any]) -> None:
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result))
    tmp.replace(path)


class Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total: int, label: str, enabled: bool = True) -> None:
        self.total, self.label, self.done = total, label, 0
        self.enabled = enabled and total > 0
        self.t0 = time.perf_counter()

    def step(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = self.done / self.total
        bar = "#" * int(30 * frac)
        el = time.perf_counter() - self.t0
        sys.stderr.write(f"\r{self.label:<18} [{bar:<30}] {self.done}/{self.total} {el:6.1f}s")
        if self.done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_suite(
    specs: Sequence[TrialSpec],
    *,
    out: Path | None = None,
    tag: str = "trials",
    workers: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run ``specs`` (resuming from ``out``); results in spec order."""
    if executor not in ("local", "ray"):
        raise ValueError(f"executor={executor!r}: expected 'local' or 'ray'")
    if workers < 1:
        raise ValueError(f"workers={workers!r}: expected an integer >= 1")
    results: list[dict[str, Any] | None] = [None] * len(specs)
    todo: list[int] = []
    for i, spec in enumerate(specs):
        path = _trial_path(out, spec, tag)
        if path is not None and path.is_file():
            try:
                stored = json.loads(path.read_text())
            except json.JSONDecodeError:
                stored = None  # a damaged file is rerun
            # the key names scenario, mode, seed and overrides only: a file from
            # another controller configuration, cycle limit or stopping rule, or
            # from an older trial runner, is rerun and overwritten, never reused
            if (
                isinstance(stored, dict)
                and stored.get("config") == _recorded(spec)
                and stored.get("schema") == TRIAL_SCHEMA
                and stored.get("run") == run_record(spec)
            ):
                results[i] = stored
                continue
        todo.append(i)
    bar = Progress(len(specs), tag, progress)
    bar.step(len(specs) - len(todo)) if len(todo) < len(specs) else None
    if executor == "ray":
        _run_ray(specs, todo, results, out, tag, workers, ray_address, bar)
    elif workers == 1 or len(todo) <= 1:
        for i in todo:
            res = run_spec(specs[i])
            results[i] = res
            _save(_trial_path(out, specs[i], tag), res)
            bar.step()
    else:
        _run_pool(specs, todo, results, out, tag, workers, bar)
    return [r for r in results if r is not None]


def _run_pool(
    specs: Sequence[TrialSpec],
    todo: list[int],
    results: list[Any],
    out: Path | None,
    tag: str,
    workers: int,
    bar: Progress,
) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch/OpenMP state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futs = {pool.submit(run_spec, specs[i]): i for i in todo}
        for fut in as_completed(futs):
            i = futs[fut]
            results[i] = fut.result()
            _save(_trial_path(out, specs[i], tag), results[i])
            bar.step()


def _run_ray(
    specs: Sequence[TrialSpec],
    todo: list[int],
    results: list[Any],
    out: Path | None,
    tag: str,
    workers: int,
    address: str | None,
    bar: Progress,
) -> None:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - exercised when the extra is absent
        raise ValueError(
            "executor 'ray' needs the 'cluster' extra: pip install 'cadet[cluster]'"
        ) from exc
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = workers
        ray.init(**kwargs, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_spec)
        pending = {remote.remote(specs[i]): i for i in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                results[i] = ray.get(ref)
                _save(_trial_path(out, specs[i], tag), results[i])
                bar.step()
    finally:
        if started:
            ray.shutdown()
