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
