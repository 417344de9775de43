"""The fake streamer's state machine, validity, injected network faults and goal checks:
it is the only end-to-end oracle of the safety layer.

Added after a mutation audit of the dVRK I/O modules (47 non-equivalent survivors).
"""

import json
import socket
import time

import numpy as np
import pytest

from cadet_ppl.dvrk import wire
from cadet_ppl.dvrk.fake import FakeSocketStreamer, NetworkConditions

ADDR = ("127.0.0.1", 9)


def servo(t, cmd="servo_cp"):
    return json.dumps(
        {cmd: {"Goal": {"Translation": list(t), "Rotation": np.eye(3).tolist()}}}
    ).encode()


def test_goals_ignored_before_homing(fake_factory):
    fk = fake_factory(enabled=True, homed=False)
    fk.handle_datagram(servo([0.01, 0, -0.1]), ADDR)
    assert fk.goals == [] and np.allclose(fk.setpoint_pose()[:3, 3], [0, 0, -0.1])


def test_goals_ignored_while_homing(fake_factory):
    fk = fake_factory(enabled=True, homed=True, home_duration_s=1.0)
    fk.handle_datagram(b'{"home":""}', ADDR)
    assert fk.state()[2]  # busy homing
    fk.handle_datagram(servo([0.01, 0, -0.1]), ADDR)
    assert fk.goals == [] and np.allclose(fk.setpoint_pose()[:3, 3], [0, 0, -0.1])


def test_implausible_goal_translation_rejected(fake_factory):
    fk = fake_factory(enabled=True, homed=True)
    fk.handle_datagram(servo([500.0, 0, -0.1]), ADDR)
    assert fk.goals == [] and any("out of range" in k for k in fk.rejected)
    assert np.allclose(fk.setpoint_pose()[:3, 3], [0, 0, -0.1])


def test_move_cp_respects_its_speed(fake_factory):
    fk = fake_factory(enabled=True, homed=True, move_speed_m_s=0.01)
    t0 = time.monotonic()
    fk.handle_datagram(servo([0.01, 0, -0.1], "move_cp"), ADDR)
    time.sleep(0.2)
    x = fk.setpoint_pose()[0, 3]
    elapsed = time.monotonic() - t0  # a busy machine may sleep longer: bound by it
    # ~2 mm after 0.2 s at 10 mm/s, not the whole 10 mm at once
    assert 0.0005 < x <= 0.01 * elapsed + 0.001, (x, elapsed)
    assert fk.state()[2]


def test_poses_invalid_until_homed(fake_factory):
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.bind(("127.0.0.1", 0))
    c.settimeout(1.0)
    try:
        fake_factory(send_to=c.getsockname(), enabled=True, homed=False)
        for _ in range(20):
            m = json.loads(c.recvfrom(4096)[0])
            if "measured_cp" in m:
                assert wire.parse_pose(m["measured_cp"])[2] is False
                break
        else:
            pytest.fail("no measured_cp")
    finally:
        c.close()


def test_reorder_reorders(fake_factory):
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.bind(("127.0.0.1", 0))
    c.settimeout(0.05)
    try:
        fake_factory(
            send_to=c.getsockname(),
            enabled=True,
            homed=True,
            seed=1,
            network=NetworkConditions(reorder=0.5, reorder_delay_s=0.03),
        )
        ts, end = [], time.monotonic() + 0.6
        while time.monotonic() < end:
            try:
                m = json.loads(c.recvfrom(4096)[0])
            except TimeoutError:
                continue
            if "measured_cp" in m:
                ts.append(m["measured_cp"]["Timestamp"])
        assert len(ts) > 20
        assert any(b < a for a, b in zip(ts, ts[1:])), "no datagram overtaken"
    finally:
        c.close()


def test_resume_does_not_clear_a_fault(fake_factory):
    fk = fake_factory(enabled=True, homed=True)
    fk.inject_fault("x")
    fk.handle_datagram(b'{"resume":""}', ADDR)
    assert fk.state()[0] == "FAULT"


def test_home_needs_enabled(fake_factory):
    fk = fake_factory(enabled=False, homed=False)
    fk.handle_datagram(b'{"home":""}', ADDR)
    assert fk.rejected["home ignored: not ENABLED"] == 1
    time.sleep(0.15)
    assert fk.state() == ("DISABLED", False, False)


@pytest.mark.parametrize("how", ["fault", "pause", "disable"])
def test_fault_pause_disable_stop_the_arm(fake_factory, how):
    fk = fake_factory(enabled=True, homed=True, lag_s=0.5)
    fk.handle_datagram(servo([0.02, 0, -0.1]), ADDR)
    time.sleep(0.05)
    if how == "fault":
        fk.inject_fault("x")
    else:
        fk.handle_datagram(json.dumps({how: ""}).encode(), ADDR)
    x_stop = fk.measured_pose()[0, 3]
    time.sleep(0.3)
    # held where it was: it does not keep creeping toward the old goal (0.02 m)
    assert x_stop < 0.019
    assert fk.measured_pose()[0, 3] == pytest.approx(x_stop, abs=5e-4)
    assert fk.setpoint_pose()[0, 3] == pytest.approx(x_stop, abs=5e-4)


def test_boolean_goal_entries_rejected(fake_factory):
    fk = fake_factory(enabled=True, homed=True)
    fk.handle_datagram(b'{"servo_cp":{"Goal":{"Translation":[0.0,true,-0.1]}}}', ADDR)
    assert fk.goals == []


def test_probabilities_below_one():
    for field in ("loss", "reorder"):
        with pytest.raises(ValueError, match=field):
            NetworkConditions(**{field: 1.0})


def test_any_datagram_redirects_the_reply_address(fake_factory):
    # osaSocket replies to the last sender, whatever it sent (garbage included)
    fk = fake_factory(send_to=("127.0.0.1", 1), enabled=True, homed=True)
    fk.handle_datagram(b"\xff\xfe not json", ("127.0.0.1", 4242))
    assert fk.destination == ("127.0.0.1", 4242) and fk.rejected["malformed"] == 1


def test_a_goal_with_a_singular_rotation_is_rejected_not_also_accepted():
    """It was recorded in goals and counted as accepted, and then rejected."""
    f = FakeSocketStreamer(send_to=None, enabled=True, homed=True)
    try:
        bad = {"Rotation": [[0, 0, 0]] * 3, "Translation": [0.03, 0.0, -0.1]}
        f.handle_datagram(json.dumps({"servo_cp": {"Goal": bad}}).encode(), ("127.0.0.1", 9))
        assert f.goals == [] and f.accepted["servo_cp"] == 0
        assert f.rejected["servo_cp: Goal rotation is singular"] == 1
    finally:
        f.close()
