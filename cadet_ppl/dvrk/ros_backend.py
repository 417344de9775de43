"""Optional: the CRTK backend over the dVRK's ROS Python client (``crtk`` + ``dvrk``).

Use it where the dVRK runs with ROS (``dvrk_console_json`` / ``dvrk_system``) and
``import crtk, dvrk, PyKDL`` works in the controller's Python; nothing else in
this package needs ROS. It is imported lazily and not exercised by the tests::

    from cadet_ppl.dvrk.ros_backend import CrtkRosBackend
    backend = CrtkRosBackend("PSM1")       # creates crtk.ral("cadet_dvrk") and dvrk.psm
    ...                                    # SafetyLayer(backend, ...) as with the socket link
    backend.close()

Readings are polled from the client's subscribers (the client keeps the latest
message); their arrival time is taken when the client's timestamp changes,
so staleness checks work as with the socket backend.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.dvrk.backend import CartesianPose, OperatingState


class CrtkRosBackend:
    """:class:`~cadet_ppl.dvrk.backend.CrtkBackend` over ``dvrk.psm`` (ROS 1 or 2)."""

    def __init__(
        self, arm: str = "PSM1", *, node_name: str = "cadet_dvrk", connection_timeout_s: float = 5.0
    ) -> None:
        try:
            import crtk
            import dvrk
            import PyKDL
        except ImportError as exc:
            raise ImportError(
                "CrtkRosBackend needs the dVRK ROS Python client "
                "(crtk, dvrk, PyKDL) on the Python path"
            ) from exc
        self.arm = arm
        self._kdl = PyKDL
        self._ral = crtk.ral(node_name)
        self._psm = dvrk.psm(self._ral, arm)
        self._ral.check_connections(connection_timeout_s)
        self._ral.spin()
        self._seen: dict[str, tuple[float, float]] = {}

    def _arrival(self, name: str, stamp: float) -> float:
        last = self._seen.get(name)
        if last is None or last[0] != stamp:
            self._seen[name] = (stamp, time.monotonic())
        return self._seen[name][1]

    def _to_matrix(self, frame: Any) -> NDArray[np.float64]:
        t = np.eye(4)
        for i in range(3):
            for j in range(3):
                t[i, j] = frame.M[i, j]
            t[i, 3] = frame.p[i]
        return t

    def _to_frame(self, pose: NDArray[np.float64]) -> Any:
        kdl = self._kdl
        r = pose[:3, :3]
        rot = kdl.Rotation(*(float(x) for x in r.reshape(-1)))
        return kdl.Frame(rot, kdl.Vector(*(float(x) for x in pose[:3, 3])))

    def _pose(self, name: str) -> CartesianPose | None:
        try:
            frame, stamp = getattr(self._psm, name)(extra=True)
        except Exception:  # no message yet
            return None
        return CartesianPose(
            self._to_matrix(frame), float(stamp), True, self._arrival(name, float(stamp))
        )

    def measured_cp(self) -> CartesianPose | None:
        """``psm.measured_cp``."""
        return self._pose("measured_cp")

    def setpoint_cp(self) -> CartesianPose | None:
        """``psm.setpoint_cp``."""
        return self._pose("setpoint_cp")

    def operating_state(self) -> OperatingState | None:
        """``psm.operating_state``, ``is_homed``, ``is_busy``."""
        state = self._psm.operating_state()
        if not state:
            return None
        return OperatingState(
            str(state), bool(self._psm.is_homed()), bool(self._psm.is_busy()), time.monotonic()
        )

    def last_error(self) -> tuple[str, float] | None:
        """Not available from the client (errors are on the console)."""
        return None

    def servo_cp(self, pose: NDArray[np.float64]) -> bool:
        """``psm.servo_cp``."""
        self._psm.servo_cp(self._to_frame(pose))
        return True

    def move_cp(self, pose: NDArray[np.float64]) -> bool:
        """``psm.move_cp`` (not waited for)."""
        self._psm.move_cp(self._to_frame(pose))
        return True

    def hold(self) -> bool:
        """``psm.hold`` if the client has it, else servo to the current setpoint."""
        hold = getattr(self._psm, "hold", None)
        if callable(hold):
            hold()
        else:
            self._psm.servo_cp(self._psm.setpoint_cp())
        return True

    def enable(self) -> bool:
        """``psm.enable``."""
        return bool(self._psm.enable(1.0))

    def home(self) -> bool:
        """``psm.home``."""
        return bool(self._psm.home(1.0))

    def close(self) -> None:
        """Shut the ROS abstraction layer down."""
        self._ral.shutdown()
