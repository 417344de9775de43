"""Garbage over real sockets: the link keeps running, counts it, and recovers."""

from __future__ import annotations

import json
import socket
import time
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def _junk(rng: np.random.Generator) -> bytes:
    kind = int(rng.integers(0, 5))
    if kind == 0:
        return rng.bytes(int(rng.integers(1, 1500)))  # random, sometimes oversized
    if kind == 1:
        return b'{"measured_cp": {"Position": {"Rotation": [[1,0,0],[0,1,0],[0,0,1]], "Tr'
    if kind == 2:
        return json.dumps(
            {
                "measured_cp": {
                    "Position": {"Rotation": "eye", "Translation": [1]},
                    "Timestamp": "now",
                    "Valid": 1,
                }
            }
        ).encode()
    if kind == 3:
        return json.dumps({"operating_state": {"State": None, "IsHomed": "yes"}}).encode()
    return b'{"setpoint_cp": ' + b"[" * 600 + b"]" * 600 + b"}"


@settings(
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(seed=st.integers(0, 2**31 - 1))
def test_garbage_to_the_client_socket_never_stops_the_link(rig: Any, seed: int) -> None:
    rng = np.random.default_rng(seed)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        attacker.bind(("127.0.0.1", 0))
        before = rig.backend.stats["received"]
        for _ in range(10):
            attacker.sendto(_junk(rng), rig.backend.address)
        deadline = time.monotonic() + 2.0
        while rig.backend.stats["received"] < before + 10 and time.monotonic() < deadline:
            time.sleep(0.002)
        assert rig.backend._thread.is_alive() and rig.backend.stats["internal_error"] == 0
        t = time.monotonic()
        while time.monotonic() - t < 1.0:  # valid data from the fake still flows in
            m = rig.backend.measured_cp()
            if m is not None and time.monotonic() - m.received_at < 0.05:
                break
            time.sleep(0.002)
        m = rig.backend.measured_cp()
        assert np.allclose(m.translation, rig.fake.measured_pose()[:3, 3], atol=1e-3)
    finally:
        attacker.close()


def test_garbage_to_the_fake_socket_is_rejected_and_the_stream_comes_back(rig: Any) -> None:
    rng = np.random.default_rng(7)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        attacker.bind(("127.0.0.1", 0))
        deadline = time.monotonic() + 2.0
        while rig.backend.peer is None and time.monotonic() < deadline:
            time.sleep(0.002)  # the link is up: the client knows the streamer's address
        assert rig.backend.peer == rig.fake.address
        for i in range(300):
            attacker.sendto(_junk(rng), rig.fake.address)
            if i % 20 == 19:
                time.sleep(0.005)  # let the fake read (the kernel drops a flood)
        deadline = time.monotonic() + 2.0
        while rig.fake.received < 250 and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.05)
        assert rig.fake.received >= 250
        assert sum(rig.fake.rejected.values()) == rig.fake.received and rig.fake.goals == []
        # the streamer now replies to the attacker (last sender), as the real one does ...
        assert rig.fake.destination == attacker.getsockname()
        # ... until the client sends again, from the socket it receives on
        assert rig.backend.hold()
        deadline = time.monotonic() + 2.0
        while rig.fake.destination != rig.backend.address and time.monotonic() < deadline:
            time.sleep(0.005)
        assert rig.fake.destination == rig.backend.address
    finally:
        attacker.close()
