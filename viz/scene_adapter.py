"""Map a plant's scene snapshot (a plain dict) to the viewer's drawing primitives.

The viewer never touches a simulator object: it draws a :class:`SceneDrawing`,
built here from ``env.scene_snapshot()`` (live) or from a trial directory's
``scene.json`` topology plus the per-cycle columns (replay). The adapter is
tolerant: every key is optional, several spellings are accepted, and whatever
is missing is simply not drawn. All coordinates are millimetres in the plant's
2-D frame.

Snapshot keys read (first match wins; ``a.b`` means ``snap["a"]["b"]``):

================  ============================================================
primitive         keys
================  ============================================================
proxy nodes       ``proxy_nodes``, ``proxy.nodes``, ``proxy.positions``  (K_p, 2)
proxy springs     ``proxy_springs``, ``proxy.springs``, ``proxy.edges``  (E_p, 2) int
target nodes      ``target_nodes``, ``target.nodes``, ``target.positions``
target springs    ``target_springs``, ``target.springs``, ``target.edges``
adhesion          ``adhesion`` / ``adhesion_springs``: a dict of arrays
                  (``endpoints`` (E, 2, 2) or ``pairs`` (E, 2) proxy/target node
                  indices; ``stretch`` (E,); ``broken`` (E,)) or a list of
                  dicts with the same keys per spring (``a``/``b`` endpoints)
obstacles         ``obstacles``: list of ``{"segment": [[x, y], [x, y]]}``,
                  ``{"polygon": [[x, y], ...]}``, ``{"type", "points"}`` or a
                  bare (M, 2) point list (a closed polygon when M > 2)
grasper           ``grasper``, ``grasper_position``, ``grasper.position`` (2,)
grasped nodes     ``grasped_nodes``, ``grasped``, ``grasper.nodes``  proxy indices
features g / p    ``proxy_features`` / ``target_features`` (n, 2) or flat, else
                  nodes at ``proxy_feature_indices`` / ``target_feature_indices``
                  (also ``feature_indices.g`` / ``feature_indices.p``)
desired p*        ``p_desired``, ``desired_target``, ``target_desired``
command u         ``u``, ``command``  (2,) (mm) drawn as an arrow at the grasper
================  ============================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass
class SceneDrawing:
    """What the viewer draws for one instant; every array is (·, 2) or (·, 2, 2) in mm."""

    proxy_nodes: Array = field(default_factory=lambda: np.zeros((0, 2)))
    proxy_segments: Array = field(default_factory=lambda: np.zeros((0, 2, 2)))
    target_nodes: Array = field(default_factory=lambda: np.zeros((0, 2)))
    target_segments: Array = field(default_factory=lambda: np.zeros((0, 2, 2)))
    adhesion_segments: Array = field(default_factory=lambda: np.zeros((0, 2, 2)))
    adhesion_stretch: Array = field(default_factory=lambda: np.zeros(0))
    adhesion_broken: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    obstacle_segments: Array = field(default_factory=lambda: np.zeros((0, 2, 2)))
    proxy_features: Array = field(default_factory=lambda: np.zeros((0, 2)))
    target_features: Array = field(default_factory=lambda: np.zeros((0, 2)))
    desired_features: Array = field(default_factory=lambda: np.zeros((0, 2)))
    grasper: Array | None = None
    command: Array | None = None

    def points(self) -> Array:
        """All drawn points (M, 2), for bounds and the default camera."""
        parts = [
            self.proxy_nodes,
            self.target_nodes,
            self.proxy_features,
            self.target_features,
            self.desired_features,
            self.obstacle_segments.reshape(-1, 2),
        ]
        if self.grasper is not None:
            parts.append(self.grasper.reshape(1, 2))
        return np.concatenate([p.reshape(-1, 2) for p in parts], axis=0)

    def is_empty(self) -> bool:
        return self.points().shape[0] == 0


def _get(snap: dict[str, Any], *keys: str) -> Any:
    for key in keys:
        obj: Any = snap
        for part in key.split("."):
            if isinstance(obj, dict) and part in obj and obj[part] is not None:
                obj = obj[part]
            else:
                obj = None
                break
        if obj is not None:
            return obj
    return None


def _xy(value: Any) -> Array:
    """(n, 2) float array from an (n, 2) or flat (2n,) sequence; empty on failure."""
    if value is None:
        return np.zeros((0, 2))
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return np.zeros((0, 2))
    if arr.size == 0 or arr.size % 2:
        return np.zeros((0, 2))
    return arr.reshape(-1, 2)


def _index_pairs(value: Any) -> NDArray[np.int64]:
    if value is None:
        return np.zeros((0, 2), dtype=np.int64)
    if isinstance(value, dict):  # {"pairs": ..., "rest_length": ...}
        value = _get(value, "pairs", "indices", "edges")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return np.zeros((0, 2), dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] < 2:
        return np.zeros((0, 2), dtype=np.int64)
    return arr[:, :2].astype(np.int64)


def _segments(nodes: Array, pairs: NDArray[np.int64]) -> Array:
    if nodes.shape[0] == 0 or pairs.shape[0] == 0:
        return np.zeros((0, 2, 2))
    ok = (pairs >= 0).all(axis=1) & (pairs < nodes.shape[0]).all(axis=1)
    pairs = pairs[ok]
    return np.stack([nodes[pairs[:, 0]], nodes[pairs[:, 1]]], axis=1)


def _features(snap: dict[str, Any], which: str, nodes: Array) -> Array:
    direct = _get(snap, f"{which}_features", f"{which}.features")
    if direct is not None:
        return _xy(direct)
    letter = "g" if which == "proxy" else "p"
    idx = _get(
        snap, f"{which}_feature_indices", f"feature_indices.{letter}", f"{which}.feature_indices"
    )
    if idx is None or nodes.shape[0] == 0:
        return np.zeros((0, 2))
    idx = np.asarray(idx, dtype=np.int64).ravel()
    idx = idx[(idx >= 0) & (idx < nodes.shape[0])]
    return nodes[idx]


def _adhesion(snap: dict[str, Any], proxy: Array, target: Array) -> tuple[Array, Array, Any]:
    raw = _get(snap, "adhesion", "adhesion_springs")
    empty = (np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, bool))
    if raw is None:
        return empty
    if isinstance(raw, list):  # one dict per spring -> a dict of arrays
        if not raw or not all(isinstance(r, dict) for r in raw):
            return empty
        r0 = raw[0]
        conv: dict[str, Any] = {
            "stretch": [r.get("stretch", r.get("stretch_ratio", 1.0)) for r in raw],
            "broken": [bool(r.get("broken", False)) for r in raw],
        }
        if "a" in r0 and "b" in r0:
            conv["endpoints"] = [[r["a"], r["b"]] for r in raw]
        elif "endpoints" in r0:
            conv["endpoints"] = [r["endpoints"] for r in raw]
        else:
            conv["pairs"] = [r.get("pair", r.get("pairs", r.get("indices"))) for r in raw]
        raw = conv
    if not isinstance(raw, dict):
        return empty
    ends = _get(raw, "endpoints", "segments")
    if ends is not None:
        segs = _xy(ends).reshape(-1, 2, 2)
    else:
        pairs = _index_pairs(_get(raw, "pairs", "indices"))
        ok = (
            (pairs >= 0).all(axis=1)
            & (pairs[:, 0] < proxy.shape[0])
            & (pairs[:, 1] < target.shape[0])
        )
        pairs = pairs[ok]
        segs = (
            np.stack([proxy[pairs[:, 0]], target[pairs[:, 1]]], axis=1)
            if pairs.shape[0]
            else np.zeros((0, 2, 2))
        )
    n = segs.shape[0]
    stretch_raw = _get(raw, "stretch", "stretch_ratio", "ratio")
    broken_raw = _get(raw, "broken")
    stretch = np.ones(n) if stretch_raw is None else np.asarray(stretch_raw, float).ravel()
    broken = np.zeros(n, bool) if broken_raw is None else np.asarray(broken_raw, bool).ravel()
    if stretch.shape != (n,):
        stretch = np.ones(n)
    if broken.shape != (n,):
        broken = np.zeros(n, bool)
    return segs, stretch, broken


def _obstacle_segments(raw: Any) -> Array:
    if raw is None:
        return np.zeros((0, 2, 2))
    if isinstance(raw, dict):
        raw = list(raw.values())
    out: list[Array] = []
    for ob in raw:
        closed = None
        if isinstance(ob, dict):
            kind = str(ob.get("type", ""))
            pts = _get(ob, "segment", "polygon", "points", "vertices", "endpoints")
            closed = "polygon" in ob or kind in ("polygon", "box", "poly")
            if "segment" in ob or kind == "segment":
                closed = False
        else:
            pts = ob
        pts = _xy(pts)
        if pts.shape[0] < 2:
            continue
        if closed is None:
            closed = pts.shape[0] > 2
        ends = np.roll(pts, -1, axis=0)
        segs = np.stack([pts, ends], axis=1)
        out.append(segs if closed else segs[:-1])
    return np.concatenate(out, axis=0) if out else np.zeros((0, 2, 2))


def _vec2(value: Any) -> Array | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return arr[:2].copy() if arr.size >= 2 and np.isfinite(arr[:2]).all() else None


def _node_indices(value: Any) -> NDArray[np.int64] | None:
    """``value`` as a flat array of node indices; None when absent or not indices (a
    damaged entry is not drawn, like a missing one)."""
    if value is None:
        return None
    try:
        return np.asarray(value, dtype=np.int64).ravel()
    except (TypeError, ValueError, OverflowError):
        return None


def adapt_scene(snapshot: dict[str, Any] | None) -> SceneDrawing:
    """Build a :class:`SceneDrawing` from a scene snapshot dict (missing keys are skipped)."""
    snap = snapshot or {}
    proxy = _xy(_get(snap, "proxy_nodes", "proxy.nodes", "proxy.positions", "proxy_positions"))
    target = _xy(_get(snap, "target_nodes", "target.nodes", "target.positions", "target_positions"))
    d = SceneDrawing(proxy_nodes=proxy, target_nodes=target)
    d.proxy_segments = _segments(
        proxy,
        _index_pairs(_get(snap, "proxy_springs", "proxy.springs", "proxy.edges", "proxy_edges")),
    )
    d.target_segments = _segments(
        target,
        _index_pairs(
            _get(snap, "target_springs", "target.springs", "target.edges", "target_edges")
        ),
    )
    d.adhesion_segments, d.adhesion_stretch, d.adhesion_broken = _adhesion(snap, proxy, target)
    d.obstacle_segments = _obstacle_segments(_get(snap, "obstacles"))
    d.proxy_features = _features(snap, "proxy", proxy)
    d.target_features = _features(snap, "target", target)
    d.desired_features = _xy(
        _get(snap, "p_desired", "desired_target", "target_desired", "desired_features", "desired")
    )
    grasper = _vec2(_get(snap, "grasper_position", "grasper.position", "grasper"))
    if grasper is None and proxy.shape[0]:
        idx = _node_indices(_get(snap, "grasped_nodes", "grasped", "grasper.nodes"))
        if idx is not None:
            idx = idx[(idx >= 0) & (idx < proxy.shape[0])]
            if idx.size:
                grasper = proxy[idx].mean(axis=0)
    d.grasper = grasper
    d.command = _vec2(_get(snap, "u", "command"))
    return d


def _restretch(adh: dict[str, Any], static: dict[str, Any], cur: dict[str, Any]) -> dict[str, Any]:
    """Adhesion by index pairs at the current nodes (replay).

    The stretch is recomputed as current length / rest length, the rest length
    being the static snapshot's length divided by its stretch (or the static
    length itself when it carries no stretch). ``broken`` stays the static one.
    """
    out = {k: v for k, v in adh.items() if k != "endpoints"}
    pairs = _index_pairs(adh["pairs"])
    p0 = _xy(_get(static, "proxy_nodes", "proxy.nodes", "proxy.positions"))
    t0 = _xy(_get(static, "target_nodes", "target.nodes", "target.positions"))
    p1, t1 = _xy(cur.get("proxy_nodes")), _xy(cur.get("target_nodes"))
    n = pairs.shape[0]
    if (
        n == 0
        or min(p0.shape[0], p1.shape[0]) <= pairs[:, 0].max()
        or min(t0.shape[0], t1.shape[0]) <= pairs[:, 1].max()
    ):
        return out
    rest = np.linalg.norm(p0[pairs[:, 0]] - t0[pairs[:, 1]], axis=1)
    s0 = adh.get("stretch")
    if s0 is not None and np.shape(s0) == (n,):
        s0 = np.asarray(s0, float)
        rest = np.where(s0 > 1e-9, rest / np.where(s0 > 1e-9, s0, 1.0), rest)
    now = np.linalg.norm(p1[pairs[:, 0]] - t1[pairs[:, 1]], axis=1)
    out["stretch"] = np.where(rest > 1e-9, now / np.maximum(rest, 1e-9), 1.0)
    return out


def snapshot_from_log(
    static: dict[str, Any] | None, columns: dict[str, Any], i: int
) -> dict[str, Any]:
    """A snapshot dict for cycle ``i`` of a trial log (replay).

    ``static`` is the trial's ``scene.json`` (topology and, possibly, initial node
    positions); ``columns`` the log's columns. Per-cycle ``scene_nodes`` (N, K, 2)
    replace the static node positions (proxy nodes first, then target nodes), and
    with them the adhesion endpoints, stretch and the grasper position; features
    come from the ``g`` / ``p`` columns, the command from ``u``. Optional columns
    ``adhesion_stretch`` / ``adhesion_broken`` (N, A) override the adhesion state,
    and ``obstacle_present`` (N,) shows or hides ``obstacles_seen`` (otherwise
    both are the static snapshot's, i.e. the trial's end state).
    """
    snap: dict[str, Any] = dict(static or {})
    nodes = columns.get("scene_nodes")
    if nodes is not None and i < len(nodes):
        cur = np.asarray(nodes[i], dtype=float).reshape(-1, 2)
        n_proxy = _xy(_get(snap, "proxy_nodes", "proxy.nodes", "proxy.positions")).shape[0]
        n_target = _xy(_get(snap, "target_nodes", "target.nodes", "target.positions")).shape[0]
        if n_proxy == 0 and n_target == 0:
            n_proxy = int(_get(snap, "n_proxy_nodes") or cur.shape[0])
        snap["proxy_nodes"] = cur[:n_proxy]
        snap["target_nodes"] = cur[n_proxy : n_proxy + n_target] if n_target else cur[n_proxy:]
        adh = snap.get("adhesion")
        if isinstance(adh, dict) and adh.get("pairs") is not None:
            snap["adhesion"] = _restretch(adh, static or {}, snap)
        idx = _node_indices(_get(snap, "grasped_nodes", "grasped"))
        if idx is not None:
            proxy = snap["proxy_nodes"]
            if idx.size and (idx >= 0).all() and (idx < proxy.shape[0]).all():
                snap["grasper_position"] = proxy[idx].mean(axis=0)
    adh = snap.get("adhesion")
    if isinstance(adh, dict):
        for col, key in (("adhesion_stretch", "stretch"), ("adhesion_broken", "broken")):
            if col in columns and i < len(columns[col]):
                snap["adhesion"] = adh = {**adh, key: np.asarray(columns[col][i])}
    present = columns.get("obstacle_present")
    if present is not None and i < len(present):
        seen = (static or {}).get("obstacles_seen") or (static or {}).get("obstacles") or []
        snap["obstacles"] = list(seen) if bool(present[i]) else []
    for col, key in (("g", "proxy_features"), ("p", "target_features"), ("u", "u")):
        if col in columns and i < len(columns[col]):
            snap[key] = np.asarray(columns[col][i], dtype=float)
    if "p_desired" in columns and _get(snap, "p_desired") is None:
        pd = np.asarray(columns["p_desired"], dtype=float)
        snap["p_desired"] = pd[i] if pd.ndim == 2 else pd
    return snap
