"""`cadet codegen`: the generated C, built with the system compiler, matches the Python solve."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from ocp.bench import main as bench_main
from ocp.c_program import demo_problem, parse_output, run_program
from ocp.codegen import build_library
from ocp.codegen_cli import main as codegen_main

from .conftest import N_P, M, T

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def test_codegen_bundle_runs_and_matches_python(tmp_path, raw_planners, capsys):
    out = tmp_path / "bundle"
    assert codegen_main(["--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    for name in ("cadet_mpc.c", "cadet_mpc.h", "libcadet_mpc.so", "README.md", "main.c"):
        assert (out / name).is_file(), name
    readme = (out / "README.md").read_text()
    assert "`p_t` | (12, 1) | mm" in readme and "kkt_residual" in readme
    # build the demo program ourselves with the system compiler, then run it
    (out / "mpc_demo").unlink()
    import subprocess

    subprocess.run(
        ["gcc", "-O2", "main.c", "-L.", "-lcadet_mpc", "-Wl,-rpath,$ORIGIN", "-o", "mpc_demo"],
        cwd=out,
        check=True,
    )
    u_c, kkt, tier = parse_output(run_program(out / "mpc_demo"), T)
    problem = demo_problem(N_P, M)
    for name in ("ipopt", "osqp", "codegen"):
        res = raw_planners[name].solve(problem)
        np.testing.assert_allclose(u_c, res.u_sequence, atol=1e-5, rtol=0, err_msg=name)
    assert kkt <= 1e-6 and tier in (1, 2)
    assert np.max(np.abs(u_c)) == pytest.approx(problem.u_max)  # the demo has active bounds


def test_library_cache_is_reused(codegen_cache):
    a = build_library(N_P, M, T, 0, codegen_cache)
    b = build_library(N_P, M, T, 0, codegen_cache)
    assert a == b and a.is_file() and codegen_cache in a.parents


def test_bench_quick_writes_shared_json(tmp_path, codegen_cache, monkeypatch, capsys):
    monkeypatch.setenv("CADET_CACHE_DIR", str(codegen_cache))
    path = tmp_path / "mpc.json"
    assert bench_main(["--quick", "--json", str(path)]) == 0
    rows = json.loads(path.read_text())["results"]
    names = {r["name"] for r in rows}
    assert names == {"mpc/ipopt", "mpc/osqp", "mpc/codegen", "mpc/codegen_c"}
    for r in rows:
        assert set(r) >= {"name", "params", "p50_us", "p99_us", "samples"}
        assert r["params"] == {"n_p": 12, "m": 2, "T": 10} and r["p50_us"] > 0
    assert "mpc/codegen_c" in capsys.readouterr().out
