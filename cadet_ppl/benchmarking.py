"""Shared benchmark harness: time a callable, print a table, write JSON.

Every ``cadet bench ...`` command writes
``{"results": [{"name", "params", "p50_us", "p99_us", "samples", ...}], "machine": {...}}``
(:func:`machine_info`: host, CPU count, threads, library versions).
Benchmarks measure; tests never assert wall-clock times.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cadet_ppl.atomic import write_json_atomic


def time_calls(
    fn: Callable[[int], Any], samples: int = 500, warmup: int = 20
) -> dict[str, float | int]:
    """Call ``fn(i)`` ``warmup + samples`` times; return p50/p99 in microseconds.

    ``fn`` receives the call index so it can vary its inputs every call.
    """
    for i in range(warmup):
        fn(i)
    ts = np.empty(samples)
    for i in range(samples):
        t0 = time.perf_counter_ns()
        fn(warmup + i)
        ts[i] = (time.perf_counter_ns() - t0) / 1e3
    return {
        "p50_us": float(np.percentile(ts, 50)),
        "p99_us": float(np.percentile(ts, 99)),
        "samples": int(samples),
    }


def result(name: str, params: dict[str, Any], timing: dict[str, Any], **extra: Any) -> dict:
    """One result row in the shared JSON format."""
    row = {"name": name, "params": dict(params), **timing}
    row.update(extra)
    return row


def print_table(rows: Iterable[dict]) -> None:
    """Print result rows as an aligned table."""
    rows = list(rows)
    print(f"{'name':<28} {'params':<34} {'p50_us':>10} {'p99_us':>10} {'samples':>8}")
    for r in rows:
        params = ",".join(f"{k}={v}" for k, v in r["params"].items())
        print(
            f"{r['name']:<28} {params:<34} {r['p50_us']:>10.1f} {r['p99_us']:>10.1f} "
            f"{r['samples']:>8d}"
        )


def check_json_path(path: str | Path | None) -> None:
    """``ValueError`` naming ``--json`` unless ``path`` (if given) can be written;
    call it before benchmarking."""
    if path is not None:
        from cadet_ppl.experiments.report import check_out_path

        check_out_path("--json", path, directory=False)


MAX_SAMPLES = 1_000_000
"""Largest ``--samples`` (timings are held in memory: 1e14 ran out of it)."""


def check_samples(samples: int, lo: int = 1) -> None:
    """``ValueError`` naming ``--samples`` unless it is an integer in [``lo``, MAX_SAMPLES]."""
    if not lo <= samples <= MAX_SAMPLES:
        raise ValueError(f"--samples={samples}: expected an integer in [{lo}, {MAX_SAMPLES}]")


def check_args(samples: int, json_path: str | Path | None, lo: int = 1) -> None:
    """The checks every ``cadet bench`` command makes before timing anything:
    ``--samples`` an integer >= ``lo``, ``--json`` writable (ValueError naming the flag)."""
    check_samples(samples, lo)
    check_json_path(json_path)


def publish(rows: list[dict], json_path: str | Path | None) -> None:
    """Print the rows as a table and write them (with :func:`machine_info`) to ``json_path``."""
    print_table(rows)
    write_json(rows, json_path)


def machine_info() -> dict[str, Any]:
    """Where the numbers were measured: host, CPU count, Python, thread settings and
    the versions of the libraries that do the work (those already imported)."""
    import os
    import platform
    import sys
    from importlib import metadata

    info: dict[str, Any] = {
        "host": platform.node(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
    }
    torch = sys.modules.get("torch")
    if torch is not None:
        info["torch_threads"] = int(torch.get_num_threads())
    versions = {}
    for dist in ("numpy", "torch", "pyro-ppl", "gpytorch", "casadi", "osqp", "pymunk"):
        module = {"pyro-ppl": "pyro"}.get(dist, dist)
        if module in sys.modules:
            try:
                versions[dist] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                pass
    info["versions"] = versions
    return info


def write_json(rows: Iterable[dict], path: str | Path | None, **top: Any) -> None:
    """Write ``{"results": rows, "machine": machine_info(), **top}`` to ``path``
    atomically (no half-written file)."""
    if path is None:
        return
    write_json_atomic(path, {"results": list(rows), "machine": machine_info(), **top})
