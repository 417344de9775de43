"""A ROS-free dVRK link: the sawSocketStreamer's UDP/JSON protocol, stdlib only.

Set the dVRK streamer's ``ip``/``port`` to this machine and ``client_port``
(the streamer sends there); list ``measured_cp``, ``setpoint_cp`` and
preferably ``operating_state`` as read-commands (so the state is repeated every
period and survives packet loss), ``operating_state`` and ``error`` as
write-events, and ``servo_cp``, ``move_cp`` and the void commands ``hold``,
``enable``, ``home`` as write-commands. The streamer replies to the last
sender, so this backend sends its commands **from the socket it receives on**,
to the address the streamer's datagrams come from (or ``streamer_address``
when given, until the first datagram arrives).

A receive thread keeps the latest value of each command with its local arrival
time; malformed datagrams are counted by reason (see :attr:`stats`) and never
change the latest values. See :mod:`cadet_ppl.dvrk.wire` for the format.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.dvrk import wire
from cadet_ppl.dvrk.backend import CartesianPose, OperatingState

log = logging.getLogger(__name__)

POSE_COMMANDS = ("measured_cp", "setpoint_cp")
MESSAGE_EVENTS = ("error", "warning", "status")


class SocketStreamerBackend:
    """:class:`~cadet_ppl.dvrk.backend.CrtkBackend` over the sawSocketStreamer.

    Args:
        arm: arm name (``"PSM1"``), for messages and logs.
        client_host: local address to bind (the streamer's configured ``ip``).
        client_port: local UDP port to bind (the streamer's ``port``); 0 = any free one.
        streamer_address: ``(host, port)`` the streamer listens on, if known in
            advance; otherwise learned from the first valid datagram.
        accept_host: only datagrams from this host are used (None: any host).
        clock: monotonic clock (s), injectable for tests.
    """

    def __init__(
        self,
        arm: str = "PSM1",
        *,
        client_host: str = "127.0.0.1",
        client_port: int = 0,
        streamer_address: tuple[str, int] | None = None,
        accept_host: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.arm = arm
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[Any, float]] = {}
        self._peer = streamer_address
        self._accept_host = accept_host
        self.stats: Counter[str] = Counter()
        """Counts: ``received``, ``accepted``, ``sent``, ``send_failed`` and one
        ``malformed:<reason>`` / ``ignored:<command>`` entry per kind of problem."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((client_host, client_port))
            self._sock.settimeout(0.05)
        except OSError:
            self._sock.close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._receive_loop, name=f"dvrk-rx-{arm}", daemon=True
        )
        self._thread.start()

    # -- link ---------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The local ``(host, port)`` this backend receives on and sends from."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where commands go: the streamer's address (last valid sender)."""
        with self._lock:
            return self._peer

    def close(self) -> None:
        """Stop the receive thread and close the socket (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> SocketStreamerBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                self.stats["socket_error"] += 1
                time.sleep(0.01)
                continue
            try:
                self.handle_datagram(data, addr)
            except Exception:  # never let one datagram kill the link
                self.stats["internal_error"] += 1
                log.exception("%s: unexpected error handling a datagram", self.arm)

    def handle_datagram(self, data: bytes, addr: tuple[str, int]) -> bool:
        """Ingest one datagram (what the receive thread calls). Returns True if used.

        Each command in the datagram is decoded completely before any is stored,
        so a datagram is used whole or not at all.
        """
        self.stats["received"] += 1
        if self._accept_host is not None and addr[0] != self._accept_host:
            self.stats["ignored:foreign_host"] += 1
            return False
        try:
            decoded = self._decode_all(wire.decode(data))
        except wire.DatagramError as exc:
            reason = str(exc).split(":")[0][:60]
            self.stats[f"malformed:{reason}"] += 1
            log.debug("%s: malformed datagram from %s: %s", self.arm, addr, exc)
            return False
        now = self._clock()
        with self._lock:
            for name, value in decoded.items():
                self._latest[name] = (value, now)
            self._peer = (addr[0], addr[1])
        self.stats["accepted"] += 1
        return True

    def _decode_all(self, message: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, payload in message.items():
            if name in POSE_COMMANDS:
                out[name] = (*wire.parse_pose(payload, name), wire.reference_frame(payload))
            elif name == "operating_state":
                out[name] = wire.parse_state(payload, name)
            elif name in MESSAGE_EVENTS:
                out[name] = wire.parse_message(payload, name)
            else:
                self.stats["ignored:unknown_command"] += 1
        if not out:
            raise wire.DatagramError("no known command in datagram")
        return out

    def latest(self, name: str) -> tuple[Any, float] | None:
        """The latest decoded value of a read-command/event and its arrival time."""
        with self._lock:
            return self._latest.get(name)

    # -- CRTK read ----------------------------------------------------------------------
    def _pose(self, name: str) -> CartesianPose | None:
        item = self.latest(name)
        if item is None:
            return None
        (pose, timestamp, valid, frame), arrived = item
        return CartesianPose(
            pose=pose.copy(),
            timestamp=timestamp,
            valid=valid,
            received_at=arrived,
            reference_frame=frame,
        )

    def measured_cp(self) -> CartesianPose | None:
        """Latest ``measured_cp`` (m)."""
        return self._pose("measured_cp")

    def setpoint_cp(self) -> CartesianPose | None:
        """Latest ``setpoint_cp`` (m)."""
        return self._pose("setpoint_cp")

    def operating_state(self) -> OperatingState | None:
        """Latest ``operating_state``."""
        item = self.latest("operating_state")
        if item is None:
            return None
        (state, homed, busy), arrived = item
        return OperatingState(state=state, is_homed=homed, is_busy=busy, received_at=arrived)

    def last_error(self) -> tuple[str, float] | None:
        """Latest ``error`` event text and arrival time."""
        return self.latest("error")

    # -- CRTK write ---------------------------------------------------------------------
    def _send(self, data: bytes) -> bool:
        peer = self.peer
        if peer is None:
            self.stats["send_failed:no_peer"] += 1
            return False
        try:
            self._sock.sendto(data, peer)
        except OSError as exc:
            self.stats["send_failed"] += 1
            log.warning("%s: send to %s failed: %s", self.arm, peer, exc)
            return False
        self.stats["sent"] += 1
        return True

    def servo_cp(self, pose: NDArray[np.float64]) -> bool:
        """Send ``{"servo_cp": {"Goal": ...}}``."""
        return self._send(wire.goal_message("servo_cp", pose))

    def move_cp(self, pose: NDArray[np.float64]) -> bool:
        """Send ``{"move_cp": {"Goal": ...}}``."""
        return self._send(wire.goal_message("move_cp", pose))

    def hold(self) -> bool:
        """Send ``{"hold": ""}``."""
        return self._send(wire.void_message("hold"))

    def enable(self) -> bool:
        """Send ``{"enable": ""}``."""
        return self._send(wire.void_message("enable"))

    def home(self) -> bool:
        """Send ``{"home": ""}``."""
        return self._send(wire.void_message("home"))
