"""viz/scene_adapter.py: snapshot dicts -> drawing primitives, tolerant of missing keys."""

from __future__ import annotations

import numpy as np

from cadet_ppl.trial_log import load_trial
from viz.scene_adapter import adapt_scene, snapshot_from_log
from viz.synthetic import SyntheticScene


def test_empty_and_none_snapshots_draw_nothing():
    for snap in (None, {}, {"proxy_nodes": None, "obstacles": []}, {"unrelated": 3}):
        d = adapt_scene(snap)
        assert d.is_empty()
        assert d.grasper is None and d.command is None


def test_full_snapshot_maps_every_primitive():
    sc = SyntheticScene(nx=5, ny=3)
    d = adapt_scene(sc.snapshot(0.5, u=[0.3, -0.1]))
    assert d.proxy_nodes.shape == (15, 2) and d.target_nodes.shape == (15, 2)
    assert d.proxy_segments.shape == (len(sc.proxy_springs), 2, 2)
    # a spring's segment joins exactly its two nodes
    i, j = sc.proxy_springs[0]
    np.testing.assert_allclose(d.proxy_segments[0], d.proxy_nodes[[i, j]])
    n_adh = len(sc.adhesion_pairs)
    assert d.adhesion_segments.shape == (n_adh, 2, 2)
    assert d.adhesion_stretch.shape == (n_adh,) and d.adhesion_broken.shape == (n_adh,)
    # one open segment (1) + one closed 4-gon (4)
    assert d.obstacle_segments.shape == (5, 2, 2)
    np.testing.assert_allclose(d.proxy_features, d.proxy_nodes[sc.g_idx])
    np.testing.assert_allclose(d.target_features, d.target_nodes[sc.p_idx])
    assert d.desired_features.shape == (3, 2)
    np.testing.assert_allclose(d.grasper, d.proxy_nodes[sc.grasped].mean(axis=0))
    np.testing.assert_allclose(d.command, [0.3, -0.1])


def test_alternative_spellings():
    snap = {
        "proxy": {"nodes": [[0, 0], [1, 0], [1, 1]], "springs": [[0, 1], [1, 2], [2, 9]]},
        "target": {"positions": np.zeros(6)},  # flat (x0, y0, ...) accepted
        "adhesion": [{"a": [0, 0], "b": [0, -1], "stretch": 1.2, "broken": True}],
        "obstacles": [{"type": "polygon", "points": [[0, 0], [1, 0], [0, 1]]}, [[5, 5], [6, 6]]],
        "grasper": {"position": [0.5, 0.5]},
        "feature_indices": {"g": [0, 2, 99]},
        "desired_target": [1, 2, 3, 4],
    }
    d = adapt_scene(snap)
    assert d.proxy_segments.shape == (2, 2, 2)  # the out-of-range spring is dropped
    assert d.target_nodes.shape == (3, 2)
    assert d.adhesion_segments.shape == (1, 2, 2) and d.adhesion_broken.tolist() == [True]
    assert d.obstacle_segments.shape == (3 + 1, 2, 2)
    np.testing.assert_allclose(d.grasper, [0.5, 0.5])
    assert d.proxy_features.shape == (2, 2)
    assert d.desired_features.shape == (2, 2)


def test_snapshot_from_log_replays_nodes_and_stretch(trial_dir):
    log = load_trial(trial_dir)
    first = adapt_scene(snapshot_from_log(log.scene, log.columns, 0))
    last = adapt_scene(snapshot_from_log(log.scene, log.columns, len(log) - 1))
    assert first.proxy_nodes.shape == last.proxy_nodes.shape == (40, 2)
    assert not np.allclose(first.proxy_nodes, last.proxy_nodes)  # nodes move per cycle
    np.testing.assert_allclose(first.adhesion_stretch, 1.0, atol=1e-9)
    assert np.all(last.adhesion_stretch > 1.0)
    np.testing.assert_allclose(last.proxy_features.ravel(), log["g"][-1])
    np.testing.assert_allclose(last.command, log["u"][-1])


def test_replay_shows_the_obstacle_and_adhesion_of_each_cycle(tmp_path):
    """A transient block and an adhesion failure replayed: the obstacle appears and goes,
    and springs break, at the cycles they did (scene.json alone is the end state)."""
    from cadet_ppl.run_cmd import main as run_main
    from cadet_ppl.trial_log import load_trial
    from viz.scene_adapter import snapshot_from_log

    block, fail = tmp_path / "block", tmp_path / "fail"
    common = ["--seed", "3", "--max-cycles", "40", "--quiet"]
    assert (
        run_main([*common, "--obstacle-at", "1.2", "--release-at", "3", "--out", str(block)]) == 0
    )
    assert run_main([*common, "--adhesion-failure-at", "1.5", "--out", str(fail)]) == 0
    log = load_trial(block)
    t, engaged = log.columns["t"], log.columns["engaged"]
    shown = [bool(snapshot_from_log(log.scene, log.columns, i)["obstacles"]) for i in range(len(t))]
    assert not any(s for s, tk in zip(shown, t) if tk < 1.2 - 1e-9)
    assert any(s for s, tk in zip(shown, t) if 1.2 <= tk < 3.0) and not shown[-1]
    assert all(s for s, e in zip(shown, engaged) if e)  # engaged only with an obstacle drawn
    log = load_trial(fail)
    broken = [
        np.asarray(snapshot_from_log(log.scene, log.columns, i)["adhesion"]["broken"]).any()
        for i in range(len(log))
    ]
    assert not broken[0] and broken[-1]
