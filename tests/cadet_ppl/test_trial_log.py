import numpy as np
import pytest

from cadet_ppl.trial_log import TrialRecorder, load_trial


def test_roundtrip(tmp_path):
    rec = TrialRecorder()
    for i in range(5):
        rec.append(
            t=0.1 * i,
            g=np.arange(4.0) + i,
            p=np.arange(2.0),
            u=np.ones(2),
            kind=i % 3,
            belief=np.array([0.2, 0.5, 0.3]),
            entropy=1.0,
            error=3.0 - i,
            status="ok",
        )
    rec.write(
        tmp_path / "trial",
        {"seed": 1},
        scene={"springs": [[0, 1]]},
        extra_arrays={"p_desired": np.zeros(2)},
    )
    log = load_trial(tmp_path / "trial")
    assert len(log) == 5
    assert log["g"].shape == (5, 4) and log.kinds[:3] == ["probe", "task", "hold"]
    assert log.summary == {"seed": 1} and log.scene == {"springs": [[0, 1]]}
    np.testing.assert_array_equal(log["error"], 3.0 - np.arange(5))


def test_not_a_trial(tmp_path):
    with pytest.raises(ValueError, match="not a trial directory"):
        load_trial(tmp_path)
    (tmp_path / "cycles.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="unreadable"):
        load_trial(tmp_path)


def test_inconsistent_trial_logs_are_refused(tmp_path):
    """Columns of different lengths, a belief that is not (N, 3), a scene.json that is
    not an object: ValueError naming the file and the column (the viewer's exit 2)."""
    import json as _json

    import numpy as np
    import pytest

    from cadet_ppl.trial_log import load_trial

    n = 5
    cols = {
        "t": np.arange(n) * 0.1,
        "g": np.zeros((n, 4)),
        "p": np.zeros((n, 4)),
        "u": np.zeros((n, 2)),
        "kind": np.ones(n, int),
        "belief": np.full((n, 3), 1 / 3),
        "entropy": np.zeros(n),
        "error": np.zeros(n),
        "p_desired": np.zeros(4),
    }
    good = tmp_path / "good"
    good.mkdir()
    np.savez(good / "cycles.npz", **cols)
    assert len(load_trial(good).columns["t"]) == n
    for name, bad, match in (
        ("entropy", np.zeros(3), "column 'entropy' has 3 rows, expected 5"),
        ("belief", np.zeros((n, 2)), r"'belief' has shape \(5, 2\)"),
    ):
        d = tmp_path / name
        d.mkdir()
        np.savez(d / "cycles.npz", **{**cols, name: bad})
        with pytest.raises(ValueError, match=match):
            load_trial(d)
    (good / "scene.json").write_text(_json.dumps([1, 2, 3]))
    with pytest.raises(ValueError, match="scene.json must be a JSON object, got list"):
        load_trial(good)
