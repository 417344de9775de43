"""A small numpy rasteriser of a scene snapshot (no pygame, no matplotlib).

Good enough for snapshots and the viewer's thumbnails: springs as lines,
nodes and features as discs, the obstacle as a thick line, p_d as crosses.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

BACKGROUND = (250, 248, 244)
PROXY = (205, 120, 110)
TARGET = (215, 175, 70)
ADHESION = (90, 150, 90)
BROKEN = (190, 190, 190)
OBSTACLE = (60, 60, 70)
GRASPER = (40, 90, 200)
FEATURE = (20, 20, 20)
DESIRED = (200, 30, 160)


class _Canvas:
    def __init__(self, width: int, height: int, bounds: tuple[float, float, float, float]):
        self.img = np.empty((height, width, 3), dtype=np.uint8)
        self.img[:] = BACKGROUND
        x0, y0, x1, y1 = bounds
        self.scale = min((width - 1) / max(x1 - x0, 1e-9), (height - 1) / max(y1 - y0, 1e-9))
        self.x0, self.y1 = x0, y1

    def px(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return np.stack(
            [(pts[:, 0] - self.x0) * self.scale, (self.y1 - pts[:, 1]) * self.scale], axis=1
        )

    def _plot(self, xy: NDArray[np.float64], color: tuple[int, int, int], r: float) -> None:
        h, w, _ = self.img.shape
        ri = int(np.ceil(r))
        offs = np.array(
            [
                (i, j)
                for i in range(-ri, ri + 1)
                for j in range(-ri, ri + 1)
                if i * i + j * j <= r * r + 0.5
            ]
        )
        pts = np.rint(xy).astype(np.int64)
        allp = (pts[:, None, :] + offs[None, :, :]).reshape(-1, 2)
        ok = (allp[:, 0] >= 0) & (allp[:, 0] < w) & (allp[:, 1] >= 0) & (allp[:, 1] < h)
        allp = allp[ok]
        self.img[allp[:, 1], allp[:, 0]] = color

    def lines(self, segs: NDArray[np.float64], color: tuple[int, int, int], r: float = 0.5):
        segs = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)
        if len(segs) == 0:
            return
        a, b = self.px(segs[:, 0]), self.px(segs[:, 1])
        n = int(np.ceil(np.abs(b - a).max())) + 1
        t = np.linspace(0.0, 1.0, n)[None, :, None]
        pts = (a[:, None, :] + t * (b - a)[:, None, :]).reshape(-1, 2)
        self._plot(pts, color, r)

    def discs(self, pts: NDArray[np.float64], color: tuple[int, int, int], r: float) -> None:
        if len(pts):
            self._plot(self.px(pts), color, r)

    def crosses(self, pts: NDArray[np.float64], color: tuple[int, int, int], size_mm: float):
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        d1, d2 = np.array([size_mm, size_mm]), np.array([size_mm, -size_mm])
        segs = np.concatenate(
            [np.stack([pts - d1, pts + d1], 1), np.stack([pts - d2, pts + d2], 1)]
        )
        self.lines(segs, color, 0.5)


def render_snapshot(
    snap: dict[str, Any],
    bounds: tuple[float, float, float, float],
    width: int = 320,
    height: int = 240,
) -> NDArray[np.uint8]:
    """RGB image (height, width, 3) uint8 of ``snap`` (see ``scene_snapshot``).

    ``bounds`` = (x_min, y_min, x_max, y_max) in mm of the drawn region.
    """
    cv = _Canvas(width, height, bounds)
    px_mm = cv.scale
    for ob in snap["obstacles"]:
        cv.lines(np.asarray(ob["points"])[None], OBSTACLE, max(1.0, ob["radius_mm"] * px_mm))
    for key, col in (("proxy", PROXY), ("target", TARGET)):
        x = snap[f"{key}_nodes"]
        e = snap[f"{key}_springs"]
        cv.lines(np.stack([x[e[:, 0]], x[e[:, 1]]], axis=1), col, 0.7)
        cv.discs(x, col, max(1.0, snap["node_radius_mm"] * px_mm * 0.8))
    adh = snap["adhesion"]
    ends, broken = adh["endpoints"], adh["broken"]
    cv.lines(ends[~broken], ADHESION, 0.7)
    cv.lines(ends[broken], BROKEN, 0.5)
    cv.crosses(snap["desired_target"], DESIRED, 1.5)
    cv.discs(snap["proxy_features"], FEATURE, 1.5)
    cv.discs(snap["target_features"], FEATURE, 1.5)
    cv.discs(snap["proxy_nodes"][snap["grasped_nodes"]], GRASPER, 3.0)
    return cv.img
