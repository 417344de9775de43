"""Draw a :class:`~viz.scene_adapter.SceneDrawing` into a viser scene, updating in place.

The plant's 2-D plane (mm) is laid out on the viewer's x-y plane (z = 0),
``mm_per_unit`` millimetres to one viewer unit, looked at from +z with +y up.
Every primitive is created once and then updated by assigning its props; an
update whose data did not change sends nothing (static obstacles cost nothing
after the first frame).

Colours follow the paper: proxy red, target green, desired target
configuration yellow; adhesion springs from blue (rest length) to red
(stretched by ``stretch_red`` or more), broken ones grey.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .scene_adapter import SceneDrawing

PROXY_RGB = (220, 50, 47)
TARGET_RGB = (40, 160, 60)
DESIRED_RGB = (235, 190, 0)
OBSTACLE_RGB = (70, 70, 80)
GRASPER_RGB = (60, 60, 60)
COMMAND_RGB = (120, 40, 200)
BROKEN_RGB = (170, 170, 170)


def stretch_colors(
    stretch: NDArray[Any], broken: NDArray[Any], stretch_red: float = 1.5
) -> NDArray[np.uint8]:
    """(E, 2, 3) uint8 colours: blue at stretch <= 1, red at >= ``stretch_red``, grey if broken."""
    s = np.clip((np.asarray(stretch, float) - 1.0) / max(stretch_red - 1.0, 1e-9), 0.0, 1.0)
    rgb = np.stack([40 + 200 * s, 90 * (1 - s) + 30, 230 * (1 - s) + 20], axis=-1)
    rgb[np.asarray(broken, bool)] = BROKEN_RGB
    return np.repeat(rgb[:, None, :], 2, axis=1).astype(np.uint8)


def _solid(n: int, rgb: tuple[int, int, int], pair: bool = False) -> NDArray[np.uint8]:
    """(n, 3) or, with ``pair``, (n, 2, 3) copies of one colour."""
    shape = (n, 2, 3) if pair else (n, 3)
    return np.broadcast_to(np.asarray(rgb, np.uint8), shape)


class _Layer:
    """One viser scene node whose ``points`` (and ``colors``) change over time."""

    def __init__(self, make: Any, empty_points: NDArray[Any]) -> None:
        self._make = make  # make(points, colors) -> handle
        self._empty = empty_points
        self.handle: Any = None
        self._last: tuple[bytes, bytes] | None = None
        self.sends = 0

    def update(self, points: NDArray[Any], colors: NDArray[Any] | None = None) -> None:
        visible = points.shape[0] > 0
        pts = points.astype(np.float32) if visible else self._empty
        key = (
            pts.tobytes() + bytes(str(pts.shape), "ascii"),
            b"" if colors is None else np.asarray(colors).tobytes(),
        )
        if key == self._last:
            return
        if self.handle is None:
            self.handle = self._make(pts, colors)
        else:
            if colors is not None and self.handle.colors.shape != np.shape(colors):
                # shape change: replace the node (viser props are shape-checked client side)
                self.handle.remove()
                self.handle = self._make(pts, colors)
            else:
                self.handle.points = pts
                if colors is not None:
                    self.handle.colors = colors
        self.handle.visible = visible
        self._last = key
        self.sends += 1


class SceneView:
    """The 3-D part of the viewer: organs, springs, features, grasper, obstacles."""

    def __init__(
        self,
        server: Any,
        *,
        mm_per_unit: float = 100.0,
        arrow_gain: float = 10.0,
        root: str = "/cadet",
    ) -> None:
        """``arrow_gain``: the command arrow is ``arrow_gain * |u|`` mm long, clipped to
        8-40 mm (scaled, like the markers, with the scene's extent)."""
        self.server = server
        self.scale = 1.0 / mm_per_unit
        self.arrow_gain = arrow_gain
        self.root = root
        self.updates = 0
        self._camera_set = False
        self.size_scale: float | None = None  # marker sizes follow the scene's extent
        sc = server.scene
        seg0 = np.zeros((1, 2, 3), np.float32)
        pt0 = np.zeros((1, 3), np.float32)

        def segments(name: str, rgb: tuple[int, int, int] | None, px: float) -> _Layer:
            def make(pts: Any, colors: Any) -> Any:
                col = colors if colors is not None else np.asarray(rgb, np.uint8)
                if colors is not None and colors.shape[0] != pts.shape[0]:
                    col = np.asarray(rgb or BROKEN_RGB, np.uint8)
                return sc.add_line_segments(
                    f"{root}/{name}", pts, col, thickness=px, thickness_units="screen"
                )

            return _Layer(make, seg0)

        def points(
            name: str, rgb: tuple[int, int, int], size_mm: float, shape: str = "circle"
        ) -> _Layer:
            def make(pts: Any, colors: Any) -> Any:
                col = colors if colors is not None and len(colors) == len(pts) else rgb
                return sc.add_point_cloud(
                    f"{root}/{name}",
                    pts,
                    np.asarray(col, np.uint8),
                    point_size=size_mm * (self.size_scale or 1.0) * self.scale,
                    point_shape=shape,
                    point_shading="flat",
                )

            return _Layer(make, pt0)

        def arrows(name: str, rgb: tuple[int, int, int]) -> _Layer:
            def make(pts: Any, colors: Any) -> Any:
                r = 1.2 * (self.size_scale or 1.0) * self.scale
                return sc.add_arrows(
                    f"{root}/{name}",
                    pts,
                    rgb,
                    shaft_radius=r,
                    head_radius=2.5 * r,
                    head_length=6 * r,
                )

            return _Layer(make, seg0)

        # Few nodes, many points each: every scene node costs a message per update.
        self.layers = {
            "obstacles": segments("obstacles", OBSTACLE_RGB, 5.0),
            "springs": segments("springs", None, 1.5),
            "nodes": points("nodes", PROXY_RGB, 1.5),
            "desired": points("features/desired", DESIRED_RGB, 5.0, "diamond"),
            "features": points("features/gp", PROXY_RGB, 4.0),
            "grasper": points("grasper", GRASPER_RGB, 4.0, "square"),
            "command": arrows("command", COMMAND_RGB),
        }
        sc.set_up_direction("+z")
        sc.add_grid(
            f"{root}/grid",
            width=10.0,
            height=10.0,
            plane="xy",
            position=(0.0, 0.0, -0.01),
            cell_size=0.1,
            section_size=1.0,
        )

    # ------------------------------------------------------------------------------------
    def _to3(self, xy: NDArray[Any]) -> NDArray[np.float32]:
        xy = np.asarray(xy, float).reshape(-1, 2) * self.scale
        return np.concatenate([xy, np.zeros((xy.shape[0], 1))], axis=1).astype(np.float32)

    def _seg3(self, segs: NDArray[Any]) -> NDArray[np.float32]:
        return self._to3(np.asarray(segs).reshape(-1, 2)).reshape(-1, 2, 3)

    def default_camera(self, d: SceneDrawing) -> tuple[NDArray[Any], NDArray[Any]]:
        """(position, look_at) framing the drawing from above (+z, slightly from -y)."""
        pts = d.points()
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.shape[0] == 0:
            return np.array([0.0, -0.3, 2.0]), np.zeros(3)
        lo, hi = pts.min(axis=0) * self.scale, pts.max(axis=0) * self.scale
        c = (lo + hi) / 2
        extent = max(float(np.max(hi - lo)), 0.2)
        dist = 1.1 * extent + 0.1
        # content left of centre: the panel covers the right of the page
        look = np.array([c[0] + 0.25 * extent, c[1], 0.0])
        return look + np.array([0.0, -0.15 * dist, dist]), look

    def draw(self, d: SceneDrawing) -> None:
        """Update every primitive to ``d`` (sends only what changed)."""
        L = self.layers
        if self.size_scale is None and not d.is_empty():
            pts = d.points()
            pts = pts[np.isfinite(pts).all(axis=1)]
            extent = float(np.max(np.ptp(pts, axis=0))) if pts.shape[0] > 1 else 100.0
            self.size_scale = float(np.clip(extent / 120.0, 0.05, 20.0))
        with self.server.atomic():
            L["obstacles"].update(self._seg3(d.obstacle_segments))
            segs = np.concatenate([d.proxy_segments, d.target_segments, d.adhesion_segments])
            colors = np.concatenate(
                [
                    _solid(d.proxy_segments.shape[0], PROXY_RGB, pair=True),
                    _solid(d.target_segments.shape[0], TARGET_RGB, pair=True),
                    stretch_colors(d.adhesion_stretch, d.adhesion_broken),
                ]
            )
            L["springs"].update(
                self._seg3(segs), colors if segs.shape[0] else np.zeros((1, 2, 3), np.uint8)
            )
            nodes = np.concatenate([d.proxy_nodes, d.target_nodes])
            L["nodes"].update(
                self._to3(nodes),
                np.concatenate(
                    [
                        _solid(d.proxy_nodes.shape[0], PROXY_RGB),
                        _solid(d.target_nodes.shape[0], TARGET_RGB),
                    ]
                )
                if nodes.shape[0]
                else np.zeros((1, 3), np.uint8),
            )
            L["desired"].update(self._to3(d.desired_features))
            feats = np.concatenate([d.proxy_features, d.target_features])
            L["features"].update(
                self._to3(feats),
                np.concatenate(
                    [
                        _solid(d.proxy_features.shape[0], PROXY_RGB),
                        _solid(d.target_features.shape[0], TARGET_RGB),
                    ]
                )
                if feats.shape[0]
                else np.zeros((1, 3), np.uint8),
            )
            g = d.grasper
            L["grasper"].update(self._to3(g) if g is not None else np.zeros((0, 3)))
            norm = float(np.linalg.norm(d.command)) if d.command is not None else 0.0
            if g is not None and d.command is not None and norm > 1e-9:
                k = self.size_scale or 1.0
                length = float(np.clip(self.arrow_gain * norm, 8.0 * k, 40.0 * k))
                tip = g + d.command / norm * length
                L["command"].update(self._seg3(np.stack([g, tip])[None]))
            else:
                L["command"].update(np.zeros((0, 2, 3)))
        if not self._camera_set and not d.is_empty():
            pos, look = self.default_camera(d)
            cam = self.server.initial_camera
            cam.position = tuple(pos)
            cam.look_at = tuple(look)
            for client in self.server.get_clients().values():
                client.camera.position = tuple(pos)
                client.camera.look_at = tuple(look)
            self._camera_set = True
        self.updates += 1
