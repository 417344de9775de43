"""run_suite: what resume compares (extra, scenario files), trial keys, stopping a pool."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import pytest

import sim2d
from cadet_ppl.config import CadetConfig
from cadet_ppl.experiments.suite import run_record, run_suite
from cadet_ppl.experiments.trial import TrialSpec


def _same(r):
    return {k: v for k, v in r.items() if k != "wall_time_s"}


def test_resume_reruns_a_trial_of_another_config_extra(tmp_path):
    """[controller.extra] baseline_gain changes a baseline's trial: not reused on resume."""

    def spec(extra):
        return TrialSpec(
            scenario="pancreas",
            seed=11000,
            config=CadetConfig(extra=extra),
            max_cycles=40,
            controller="jacobian_based",
        )

    a = run_suite([spec({})], out=tmp_path, progress=False)[0]
    (path,) = (tmp_path / "trials" / "trials").glob("*.json")
    assert a["config"]["extra"] == {}
    b = run_suite([spec({"baseline_gain": 0.05})], out=tmp_path, progress=False)[0]
    assert b["config"]["extra"] == {"baseline_gain": 0.05}
    assert json.loads(path.read_text())["config"]["extra"] == {"baseline_gain": 0.05}
    assert b["curves"]["error"] != a["curves"]["error"]  # rerun with the other gain
    stamp = path.stat().st_mtime_ns
    again = run_suite([spec({"baseline_gain": 0.05})], out=tmp_path, progress=False)[0]
    assert path.stat().st_mtime_ns == stamp and again == b  # the same extra resumes
    # a file from before extra was recorded reads as extra = {} (old directories resume)
    old = dict(a, config={k: v for k, v in a["config"].items() if k != "extra"})
    path.write_text(json.dumps(old))
    stamp = path.stat().st_mtime_ns
    run_suite([spec({})], out=tmp_path, progress=False)
    assert path.stat().st_mtime_ns == stamp


def test_shipped_scenarios_keep_their_keys_and_records():
    """Existing result directories still resume: same key, no scenario hash in the record."""
    assert "pancreas" in sim2d.scenario_names()
    spec = TrialSpec(scenario="pancreas", mode="coupled", seed=1000)
    assert spec.key() == "cadet-pancreas-coupled-1000"
    over = TrialSpec(
        scenario="pancreas",
        seed=1000,
        controller="jacobian_based",
        scenario_overrides={"adhesion_density": 0.2},
    )
    assert over.key() == "jacobian_based-pancreas-coupled-1000-bf788826"  # as before
    assert run_record(spec) == {"max_cycles": 400, "early_stop": True}


def test_a_scenario_file_keys_by_stem_and_contents_and_resumes_only_unchanged(tmp_path):
    src = Path(sim2d.__file__).parent / "scenarios" / "pancreas.toml"
    sc = tmp_path / "my dir" / "my-scene.toml"
    sc.parent.mkdir()
    sc.write_text(src.read_text())
    spec = TrialSpec(scenario=str(sc), seed=10001, max_cycles=20)
    key = spec.key()
    assert "/" not in key and " " not in key and key.startswith("cadet-my_scene_")
    out = tmp_path / "out"
    a = run_suite([spec], out=out, progress=False)[0]
    (path,) = (out / "trials" / "trials").glob("*.json")  # no nested folders
    assert path.name == f"{key}.json"
    assert len(a["run"]["scenario_sha256"]) == 64
    stamp = path.stat().st_mtime_ns
    run_suite([spec], out=out, progress=False)
    assert path.stat().st_mtime_ns == stamp  # unchanged file: resumed
    sc.write_text(src.read_text().replace("gap_mm = [9.0, 12.0]", "gap_mm = [9.0, 12.5]"))
    assert spec.key() != key
    b = run_suite([spec], out=out, progress=False)[0]
    assert b["run"]["scenario_sha256"] != a["run"]["scenario_sha256"]  # rerun
    # a file under the new key that records the old contents' hash: rerun too
    new = out / "trials" / "trials" / f"{spec.key()}.json"
    new.write_text(json.dumps(a))
    c = run_suite([spec], out=out, progress=False)[0]
    assert c["run"] == b["run"] and json.loads(new.read_text())["run"] == b["run"]


HELPERS = """
import os, pathlib, time

def fail(plant, spec):
    raise RuntimeError("injected trial failure")

def mark(plant, spec):
    pathlib.Path(os.environ["SUITE_MARKS"], str(spec.seed)).touch()
    time.sleep(30)
    return plant
"""


def test_a_failed_trial_stops_the_pool_at_once(tmp_path, monkeypatch):
    """Queued trials are cancelled and running workers stopped (Ctrl-C / SIGTERM alike)."""
    (tmp_path / "suite_helpers.py").write_text(HELPERS)
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.syspath_prepend(str(tmp_path))  # spawned workers get the parent's sys.path
    monkeypatch.setenv("SUITE_MARKS", str(marks))
    specs = [TrialSpec(seed=10000, max_cycles=5, plant_wrapper="suite_helpers:fail")]
    specs += [
        TrialSpec(seed=10001 + i, max_cycles=5, plant_wrapper="suite_helpers:mark")
        for i in range(8)
    ]
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match="injected"):
        run_suite(specs, workers=2, progress=False)
    elapsed = time.perf_counter() - t0
    # before: the pool waited for every queued trial (8 x 30 s over 2 workers)
    assert elapsed < 28, elapsed
    assert len(list(marks.iterdir())) < 8
    import multiprocessing

    time.sleep(0.5)
    assert not [p for p in multiprocessing.active_children() if p.name.startswith("Spawn")]


def test_sigterm_stops_a_suite_as_ctrl_c_does(tmp_path):
    """During a suite SIGTERM raises KeyboardInterrupt (exit 130), then its handler is restored."""
    seen = []

    class Plant:
        def __init__(self, plant):
            self.plant = plant

        def __getattr__(self, name):
            return getattr(self.plant, name)

        def reset_plant(self, seed):
            handler = signal.getsignal(signal.SIGTERM)
            seen.append(handler)
            assert callable(handler), "SIGTERM would kill the parent, leaving workers running"
            handler(signal.SIGTERM, None)  # what the signal would run

    import types

    mod = types.ModuleType("sigterm_helpers")
    mod.wrap = lambda plant, spec: Plant(plant)  # type: ignore[attr-defined]
    sys.modules["sigterm_helpers"] = mod
    try:
        spec = TrialSpec(seed=10000, max_cycles=5, plant_wrapper="sigterm_helpers:wrap")
        with pytest.raises(KeyboardInterrupt):
            run_suite([spec], out=tmp_path, progress=False)
    finally:
        del sys.modules["sigterm_helpers"]
    assert seen and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    assert not (tmp_path / "trials").exists()


def test_added_fields_match_the_config_defaults():
    """The resume shim fills keys added after files were written with the defaults
    (the former fixed behaviour), so those files still resume."""
    from cadet_ppl.config import CadetConfig
    from cadet_ppl.experiments.suite import ADDED_FIELDS
    from cadet_ppl.experiments.trial import config_record

    record = config_record(CadetConfig())
    assert {k: record[k] for k in ADDED_FIELDS} == ADDED_FIELDS


def test_resume_reruns_files_of_a_former_random_draw_or_none_rule(tmp_path):
    """A file from before random_probes ran the candidate draw: rerun under
    policy random, reused under any other policy (the field changes nothing
    there). A policy-none file that made excitation probes ran the former rule."""
    for policy, edit, reused in (
        ("random", lambda d: d["config"].pop("random_probes"), False),
        ("eig", lambda d: d["config"].pop("random_probes"), True),
        ("none", lambda d: d.__setitem__("excitation_probes", 1), False),
        ("eig", lambda d: d.__setitem__("excitation_probes", 1), True),
    ):
        spec = TrialSpec(seed=11002, config=CadetConfig(policy=policy), max_cycles=12)
        out = tmp_path / f"{policy}-{reused}"
        run_suite([spec], out=out, progress=False)
        (path,) = (out / "trials" / "trials").glob("*.json")
        stored = json.loads(path.read_text())
        edit(stored)
        path.write_text(json.dumps(stored))
        run_suite([spec], out=out, progress=False)
        assert (json.loads(path.read_text()) == stored) is reused, (policy, reused)


def test_resume_reruns_a_stored_trial_missing_what_the_tables_read(tmp_path):
    """A stored trial without curves.belief (or with a short one) made `eval modes
    --figures` crash with a KeyError after rewriting half the figures: now rerun."""
    spec = TrialSpec(scenario="pancreas", seed=11001, config=CadetConfig(), max_cycles=15)
    a = run_suite([spec], out=tmp_path, progress=False)[0]
    (path,) = (tmp_path / "trials" / "trials").glob("*.json")
    for damage in (
        lambda d: d["curves"].pop("belief"),
        lambda d: d["curves"].__setitem__("belief", d["curves"]["belief"][:5]),
        lambda d: d["curves"].__setitem__("belief", [[0.5, 0.5]] * d["cycles"]),
        lambda d: d.pop("identified_mode"),
        lambda d: d.__setitem__("cycles", 0),
    ):
        stored = json.loads(path.read_text())
        damage(stored)
        path.write_text(json.dumps(stored))
        b = run_suite([spec], out=tmp_path, progress=False)[0]
        assert _same(b) == _same(a)
        assert _same(json.loads(path.read_text())) == _same(a)  # rewritten whole
    stamp = path.stat().st_mtime_ns
    run_suite([spec], out=tmp_path, progress=False)
    assert path.stat().st_mtime_ns == stamp  # an intact file is reused
