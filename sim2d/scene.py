"""The pymunk scene of one trial: organs, adhesion, obstacle, grasper, disturbance.

Physics (see :mod:`sim2d.softbody` for the springs):

- every node is a non-rotating pymunk body (infinite moment); nodes held by
  the grasper are kinematic bodies moved along a smoothstep ramp over the
  first ``grasper.ramp_fraction`` of each cycle, then held, so the tissue
  settles before the end-of-cycle measurement;
- anchors are zero-length springs to a kinematic *body frame* whose periodic
  motion is the respiration/cardiac disturbance;
- only target nodes have collision shapes (circles), colliding only with the
  obstacle (a static segment with friction);
- the substep ``dt = T / ceil(T ω_max / cfl)`` keeps the explicit springs
  stable; a global drag ``γ = drag_ratio · ω_min`` (pymunk's implicit
  ``space.damping``) settles the slowest mode, and mass scaling narrows
  ``ω_max / ω_min`` (fewer substeps for the same settling).

Single-threaded spaces are bitwise deterministic across processes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymunk
from numpy.typing import NDArray

from sim2d.trial import TrialSetup, point_segment_distance

ENGAGED_GAP_MM = 0.0  # a target node touching the obstacle surface (within the slop) engages it


class Scene:
    """A running simulation of one :class:`~sim2d.trial.TrialSetup`."""

    def __init__(self, setup: TrialSetup) -> None:
        self.setup = setup
        sc = setup.scenario
        sim = sc.simulation
        self.time_s = 0.0
        self.cycle = 0
        self.grasp_offset = np.zeros(2)
        space = pymunk.Space(threaded=False)
        space.iterations = sim.iterations
        space.collision_slop = sim.collision_slop_mm
        space.collision_bias = math.exp(-sim.contact_correction_rate)
        space.damping = math.exp(-setup.drag_rate)  # velocity fraction left after 1 s
        space.gravity = (0.0, 0.0)
        self.space = space
        self.frame = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        space.add(self.frame)
        grasp = set(int(i) for i in setup.grasp)
        self.bodies: list[pymunk.Body] = []
        for i, x in enumerate(setup.rest):
            if i in grasp:
                b = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            else:
                b = pymunk.Body(float(setup.masses[i]), math.inf)
            b.position = (float(x[0]), float(x[1]))
            self.bodies.append(b)
            space.add(b)
            if i >= setup.n_proxy:
                shape = pymunk.Circle(b, sim.node_radius_mm)
                shape.friction = 1.0
                shape.filter = pymunk.ShapeFilter(group=1)
                space.add(shape)
        self.grasp_bodies = [self.bodies[i] for i in setup.grasp]
        for (i, j), k in zip(setup.edges, setup.edge_k):
            if not (i in grasp and j in grasp):  # two held nodes: the spring does nothing
                space.add(self._spring(int(i), int(j), float(k)))
        beta = sc.relaxation.fraction
        self._relaxing: list[tuple[int, pymunk.DampedSpring]] = []
        for i, k in enumerate(setup.anchor_k):
            if k > 0 and i not in grasp:
                x = (float(setup.rest[i][0]), float(setup.rest[i][1]))
                elastic = float(k) * (1.0 - beta)  # exactly k when nothing relaxes
                space.add(
                    pymunk.DampedSpring(
                        self.frame, self.bodies[i], x, (0.0, 0.0), 0.0, elastic, 0.0
                    )
                )
                if beta > 0.0:  # the Maxwell arm, whose rest point creeps (see _relax)
                    arm = pymunk.DampedSpring(
                        self.frame, self.bodies[i], x, (0.0, 0.0), 0.0, float(k) * beta, 0.0
                    )
                    space.add(arm)
                    self._relaxing.append((i, arm))
        self._relax_rate = -math.expm1(-sim.control_period_s / sc.relaxation.time_s)
        self.adhesion_springs = [
            self._spring(int(i), int(j), setup.adhesion_k) for i, j in setup.adhesion
        ]
        for s in self.adhesion_springs:
            space.add(s)
        self.adhesion_broken = np.zeros(len(self.adhesion_springs), dtype=bool)
        self.obstacles: list[NDArray[np.float64]] = []
        self._obstacle_shapes: list[pymunk.Segment] = []
        self.obstacle_pending = setup.obstacle is not None
        if setup.obstacle is not None and setup.obstacle_time_s <= 0.0:
            self._add_obstacle(setup.obstacle)
        n = setup.substeps
        n_ramp = max(1, math.ceil(sc.grasper.ramp_fraction * n))
        tau = np.linspace(0.0, 1.0, n_ramp + 1)
        smooth = tau * tau * (3.0 - 2.0 * tau)
        self._ramp_v = np.diff(smooth) / setup.dt_s  # velocity per unit command, per substep
        self._positions = setup.rest.copy()
        self._contact_force = 0.0
        self._proxy_edges = setup.edges[setup.edges[:, 0] < setup.n_proxy].copy()
        self._target_edges = setup.edges[setup.edges[:, 0] >= setup.n_proxy] - setup.n_proxy

    # ---- construction ------------------------------------------------------
    def _spring(self, i: int, j: int, k: float) -> pymunk.DampedSpring:
        """Zero-length spring with offset anchors: force k (x_j - x_i - r_ij)."""
        r = self.setup.rest[j] - self.setup.rest[i]
        half = (float(r[0]) / 2, float(r[1]) / 2)
        return pymunk.DampedSpring(
            self.bodies[i], self.bodies[j], half, (-half[0], -half[1]), 0.0, k, 0.0
        )

    def _add_obstacle(self, seg: NDArray[np.float64]) -> None:
        ob = self.setup.scenario.obstacle
        shape = pymunk.Segment(
            self.space.static_body,
            (float(seg[0]), float(seg[1])),
            (float(seg[2]), float(seg[3])),
            ob.radius_mm,
        )
        shape.friction = ob.friction
        self.space.add(shape)
        self._obstacle_shapes.append(shape)
        self.obstacles.append(np.asarray(seg, dtype=np.float64))
        self.obstacle_pending = False

    def release_obstacles(self) -> None:
        """Remove every obstacle (the release event); a pending one never appears."""
        for shape in self._obstacle_shapes:
            self.space.remove(shape)
        self._obstacle_shapes.clear()
        self.obstacles.clear()
        self.obstacle_pending = False

    # ---- disturbance ------------------------------------------------------
    def disturbance(self, t: float) -> NDArray[np.float64]:
        """Body-frame displacement (2,) mm at time ``t`` (respiration + cardiac)."""
        d = self.setup.scenario.disturbance
        a = d.respiration_amplitude_mm * math.sin(
            2 * math.pi * t / d.respiration_period_s
        ) + d.cardiac_amplitude_mm * math.sin(2 * math.pi * t / d.cardiac_period_s)
        ang = math.radians(d.direction_deg)
        return np.array([a * math.cos(ang), a * math.sin(ang)])

    # ---- stepping -----------------------------------------------------------
    def step_cycle(self, u: NDArray[np.float64]) -> None:
        """Advance one control cycle with grasper command ``u`` (2,) mm (already bounded)."""
        setup = self.setup
        dt = setup.dt_s
        du = np.asarray(u, dtype=np.float64)
        dist = self.setup.scenario.disturbance
        moving_frame = dist.respiration_amplitude_mm > 0 or dist.cardiac_amplitude_mm > 0
        t0 = self.time_s
        step = self.space.step
        grasp = self.grasp_bodies
        n_ramp = len(self._ramp_v)
        dx, dy = float(du[0]), float(du[1])
        moving = dx != 0.0 or dy != 0.0
        prev = self.disturbance(t0)
        for s in range(setup.substeps):
            if moving and s <= n_ramp:
                v = (dx * self._ramp_v[s], dy * self._ramp_v[s]) if s < n_ramp else (0.0, 0.0)
                for b in grasp:
                    b.velocity = v
            if moving_frame:
                nxt = self.disturbance(t0 + (s + 1) * dt)
                self.frame.velocity = (float(nxt[0] - prev[0]) / dt, float(nxt[1] - prev[1]) / dt)
                prev = nxt
            step(dt)
        self.cycle += 1
        self.time_s = self.cycle * setup.scenario.simulation.control_period_s
        self.grasp_offset = self.grasp_offset + du
        for i, b in zip(setup.grasp, grasp):  # remove round-off: exact kinematic positions
            b.velocity = (0.0, 0.0)
            x = setup.rest[i] + self.grasp_offset
            b.position = (float(x[0]), float(x[1]))
        if moving_frame:
            self.frame.velocity = (0.0, 0.0)
            f = self.disturbance(self.time_s)
            self.frame.position = (float(f[0]), float(f[1]))
        self._after_cycle()

    def _relax(self) -> None:
        """Move each Maxwell arm's rest point towards its node (frame coordinates)."""
        a = self._relax_rate
        fx, fy = self.frame.position
        for i, arm in self._relaxing:
            x = self._positions[i]
            r = arm.anchor_a
            arm.anchor_a = (r[0] + a * (x[0] - fx - r[0]), r[1] + a * (x[1] - fy - r[1]))

    def _after_cycle(self) -> None:
        self._positions = np.array([tuple(b.position) for b in self.bodies])
        if self._relaxing:
            self._relax()
        ev = self.setup.scenario.events
        released = self.time_s >= ev.obstacle_release_time_s - 1e-9 and bool(
            self.obstacles or self.obstacle_pending
        )
        if released:
            self.release_obstacles()
        force = 0.0
        dt = self.setup.dt_s
        if not released:  # this cycle's contacts were with the obstacle just removed
            for b in self.bodies[self.setup.n_proxy :]:
                for arb in _arbiters(b):
                    force += abs(arb.total_impulse)
        # the springs are constraints too: their impulse is applied before Chipmunk
        # scales velocities by damping^dt, so a settled contact carries a damped share
        # of the spring load; dividing by that factor reads the load itself
        self._contact_force = force / (dt * self.space.damping**dt)
        if self.time_s >= ev.adhesion_failure_time_s - 1e-9:
            self.break_adhesion(np.arange(len(self.adhesion_springs)))
        ext = self.adhesion_extension()
        over = np.flatnonzero(
            ~self.adhesion_broken & (ext > self.setup.scenario.adhesion.break_extension_mm)
        )
        if len(over):
            self.break_adhesion(over)
        if self.obstacle_pending and self.time_s >= self.setup.obstacle_time_s - 1e-9:
            self._add_obstacle(self._obstacle_ahead())

    def _obstacle_ahead(self) -> NDArray[np.float64]:
        """The trial's obstacle, moved by the contact node's displacement so far (a
        ``fixed_segment_mm`` stays where it was given), then on along the task
        direction while it would appear inside tissue."""
        c = self.setup.contact_node
        assert self.setup.obstacle is not None  # only called with an obstacle pending
        seg = np.array(self.setup.obstacle, dtype=np.float64)
        if len(self.setup.scenario.obstacle.fixed_segment_mm) != 4:
            seg = seg + np.tile(self._positions[c] - self.setup.rest[c], 2)
        tgt = self._positions[self.setup.n_proxy :]
        clear = (
            self.setup.scenario.simulation.node_radius_mm + self.setup.scenario.obstacle.radius_mm
        )
        while point_segment_distance(tgt, seg).min() <= clear + 0.5:  # never appear inside tissue
            seg = seg + np.tile(self.setup.desired_grasp_offset_mm, 2) / np.linalg.norm(
                self.setup.desired_grasp_offset_mm
            )
        return seg

    def break_adhesion(self, which: NDArray[np.int64]) -> None:
        """Remove adhesion springs ``which`` (adhesion failure)."""
        for k in np.asarray(which, dtype=np.int64):
            if not self.adhesion_broken[k]:
                self.space.remove(self.adhesion_springs[k])
                self.adhesion_broken[k] = True

    # ---- measurements --------------------------------------------------------
    @property
    def positions(self) -> NDArray[np.float64]:
        """All node positions (N, 2) mm at the end of the last cycle."""
        return self._positions

    def adhesion_extension(self) -> NDArray[np.float64]:
        """|x_j - x_i - r_ij| (A,) mm of each adhesion spring."""
        a = self.setup.adhesion
        if len(a) == 0:
            return np.zeros(0)
        x, r = self._positions, self.setup.rest
        return np.linalg.norm(x[a[:, 1]] - x[a[:, 0]] - (r[a[:, 1]] - r[a[:, 0]]), axis=1)

    @property
    def contact_force(self) -> float:
        """Total contact force between target and obstacles at the end of the cycle."""
        return self._contact_force

    def obstacle_gap(self) -> float:
        """Smallest surface distance from a target node to an obstacle (mm; inf if none)."""
        if not self.obstacles:
            return math.inf
        sim, ob = self.setup.scenario.simulation, self.setup.scenario.obstacle
        tgt = self._positions[self.setup.n_proxy :]
        d = min(point_segment_distance(tgt, s).min() for s in self.obstacles)
        return float(d - sim.node_radius_mm - ob.radius_mm)

    @property
    def engaged(self) -> bool:
        """True while the target touches an obstacle (gap ≤ 0 within the slop, or a force)."""
        return self.obstacle_gap() <= ENGAGED_GAP_MM or self._contact_force > 0.0

    def snapshot(self) -> dict[str, Any]:
        """Plain arrays for drawing (see :meth:`IndirectManipulationEnv.scene_snapshot`)."""
        st = self.setup
        npx = st.n_proxy
        x = self._positions
        r = st.rest
        a = st.adhesion
        ext = self.adhesion_extension()
        rest_len = np.linalg.norm(r[a[:, 1]] - r[a[:, 0]], axis=1) if len(a) else np.zeros(0)
        cur_len = np.linalg.norm(x[a[:, 1]] - x[a[:, 0]], axis=1) if len(a) else np.zeros(0)
        prox_e = self._proxy_edges
        targ_e = self._target_edges
        ends = np.stack([x[a[:, 0]], x[a[:, 1]]], axis=1) if len(a) else np.zeros((0, 2, 2))
        load = ext / st.scenario.adhesion.break_extension_mm
        broken = self.adhesion_broken.copy()
        return {
            "time_s": self.time_s,
            "proxy_nodes": x[:npx].copy(),
            "target_nodes": x[npx:].copy(),
            "proxy_springs": prox_e,
            "target_springs": targ_e,
            "adhesion": {
                "endpoints": ends,
                "pairs": np.stack([a[:, 0], a[:, 1] - npx], axis=1),
                "stretch": cur_len / np.maximum(rest_len, 1e-9),
                "load": load,
                "broken": broken,
            },
            "obstacles": [
                {
                    "type": "segment",
                    "points": seg.reshape(2, 2).copy(),
                    "radius_mm": st.scenario.obstacle.radius_mm,
                }
                for seg in self.obstacles
            ],
            "grasper_position": x[st.grasp].mean(axis=0),
            "grasp_offset_mm": self.grasp_offset.copy(),
            "grasped_nodes": st.grasp.copy(),
            "proxy_feature_indices": st.proxy_features.copy(),
            "target_feature_indices": st.target_features - npx,
            "proxy_features": x[st.proxy_features].copy(),
            "target_features": x[st.target_features].copy(),
            "desired_target": st.desired_target.reshape(-1, 2).copy(),
            "node_radius_mm": st.scenario.simulation.node_radius_mm,
            "engaged": self.engaged,
        }


def _arbiters(body: pymunk.Body) -> list[pymunk.Arbiter]:
    out: list[pymunk.Arbiter] = []
    body.each_arbiter(out.append)
    return out
