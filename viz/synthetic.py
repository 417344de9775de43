"""Small synthetic scenes and trials for tests, benchmarks and demos (no simulator needed).

The scene is two rectangular spring lattices (proxy above, target below)
joined by adhesion springs, a wall obstacle and a grasper on the proxy; the
trial is a probe phase, a task phase and a hold, with a belief that moves from
uniform to one mode and an error that decays. Deterministic given ``seed``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _lattice(
    nx: int, ny: int, origin: tuple[float, float], pitch: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    xs, ys = np.meshgrid(np.arange(nx) * pitch + origin[0], np.arange(ny) * pitch + origin[1])
    nodes = np.stack([xs.ravel(), ys.ravel()], axis=1)
    idx = np.arange(nx * ny).reshape(ny, nx)
    pairs = [(idx[j, i], idx[j, i + 1]) for j in range(ny) for i in range(nx - 1)]
    pairs += [(idx[j, i], idx[j + 1, i]) for j in range(ny - 1) for i in range(nx)]
    pairs += [(idx[j, i], idx[j + 1, i + 1]) for j in range(ny - 1) for i in range(nx - 1)]
    return nodes, np.asarray(pairs, dtype=np.int64)


class SyntheticScene:
    """A scene whose snapshot moves with a scalar phase ``s`` in [0, 1]."""

    def __init__(self, nx: int = 10, ny: int = 4, pitch: float = 10.0) -> None:
        self.proxy0, self.proxy_springs = _lattice(nx, ny, (0.0, 45.0), pitch)
        self.target0, self.target_springs = _lattice(nx, ny, (0.0, 0.0), pitch)
        top = np.arange((ny - 1) * nx, ny * nx)  # target's top row
        bottom = np.arange(nx)  # proxy's bottom row
        self.adhesion_pairs = np.stack([bottom, top], axis=1)[::2]
        self.g_idx = np.array([nx * ny - 1, nx * ny - nx, nx * (ny // 2) + nx // 2])
        self.p_idx = np.array([nx * (ny - 1) + 1, nx * (ny - 1) + nx - 2, nx // 2])
        self.grasped = np.array([nx * ny - nx // 2 - 1])
        self.p_desired = self.target0[self.p_idx] + np.array([8.0, 6.0])

    def static(self) -> dict[str, Any]:
        """The topology part (what a trial's ``scene.json`` holds)."""
        return {
            "proxy_nodes": self.proxy0.tolist(),
            "target_nodes": self.target0.tolist(),
            "proxy_springs": self.proxy_springs.tolist(),
            "target_springs": self.target_springs.tolist(),
            "adhesion": {"pairs": self.adhesion_pairs.tolist()},
            "obstacles": [
                {"segment": [[-10.0, -12.0], [110.0, -12.0]]},
                {"polygon": [[100.0, 10.0], [115.0, 10.0], [115.0, 30.0], [100.0, 30.0]]},
            ],
            "proxy_feature_indices": self.g_idx.tolist(),
            "target_feature_indices": self.p_idx.tolist(),
            "grasped_nodes": self.grasped.tolist(),
            "p_desired": self.p_desired.ravel().tolist(),
        }

    def nodes(self, s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        w = np.sin(np.pi * self.proxy0[:, 0] / 90.0)
        proxy = self.proxy0 + s * np.stack([8.0 * w, 6.0 + 2.0 * w], axis=1)
        target = self.target0 + s * np.stack(
            [6.0 * np.ones(len(self.target0)), 5.0 * self.target0[:, 1] / 30.0], axis=1
        )
        return proxy, target

    def snapshot(self, s: float, u: NDArray[Any] | None = None) -> dict[str, Any]:
        """A live snapshot (the ``env.scene_snapshot()`` shape) at phase ``s``."""
        proxy, target = self.nodes(s)
        a, b = self.adhesion_pairs[:, 0], self.adhesion_pairs[:, 1]
        rest = np.linalg.norm(self.proxy0[a] - self.target0[b], axis=1)
        cur = np.linalg.norm(proxy[a] - target[b], axis=1)
        stretch = cur / rest
        snap = self.static()
        snap.update(
            proxy_nodes=proxy,
            target_nodes=target,
            adhesion={"pairs": self.adhesion_pairs, "stretch": stretch, "broken": stretch > 1.25},
            grasper_position=proxy[self.grasped].mean(axis=0),
        )
        if u is not None:
            snap["u"] = np.asarray(u, float)
        return snap


def synthetic_frames(
    n: int = 120, seed: int = 0, dt: float = 0.1, scene: SyntheticScene | None = None
) -> list[dict[str, Any]]:
    """``n`` viewer frames (the dicts ``LiveViewer.publish`` takes) of a plausible trial."""
    rng = np.random.default_rng(seed)
    sc = scene or SyntheticScene()
    n_probe, n_hold = max(1, n // 4), max(1, n // 6)
    frames = []
    logits = np.zeros(3)
    for i in range(n):
        s = i / max(n - 1, 1)
        kind = 0 if i < n_probe else (2 if i >= n - n_hold else 1)
        logits += np.array([0.05, 0.25, -0.1]) + 0.1 * rng.standard_normal(3)
        b = np.exp(logits - logits.max())
        b /= b.sum()
        u = (
            np.array([0.4, 0.3])
            if kind == 1
            else rng.normal(0, 0.3, 2)
            if kind == 0
            else np.zeros(2)
        )
        proxy, target = sc.nodes(s)
        frames.append(
            {
                "t": i * dt,
                "g": proxy[sc.g_idx].ravel(),
                "p": target[sc.p_idx].ravel(),
                "u": u,
                "kind": kind,
                "belief": b,
                "entropy": float(-(b * np.log(b + 1e-300)).sum()),
                "error": float(20.0 * np.exp(-3.0 * s) + 0.2 * rng.random()),
                "backend": 0 if kind == 1 else -1,
                "status": "ok" if kind == 1 else "",
                "scene": sc.snapshot(s, u),
            }
        )
    return frames


def write_synthetic_trial(
    out_dir: str | Path, n: int = 120, seed: int = 0, with_nodes: bool = True
) -> Path:
    """A trial directory in the ``cadet run --out`` format (needs ``cadet_ppl.trial_log``)."""
    from cadet_ppl.trial_log import TrialRecorder

    sc = SyntheticScene()
    rec = TrialRecorder()
    nodes = []
    for f in synthetic_frames(n, seed, scene=sc):
        rec.append(
            t=f["t"],
            g=f["g"],
            p=f["p"],
            u=f["u"],
            kind=f["kind"],
            belief=f["belief"],
            entropy=f["entropy"],
            error=f["error"],
            backend=f["backend"],
            status=f["status"],
            score=np.nan,
            true_mode=1,
            engaged=False,
            dtr=0.1 * f["t"],
        )
        proxy, target = sc.nodes(f["t"] / max((n - 1) * 0.1, 1e-9))
        nodes.append(np.concatenate([proxy, target]))
    extra = {"p_desired": sc.p_desired.ravel()}
    if with_nodes:
        extra["scene_nodes"] = np.asarray(nodes)
    summary = {
        "scenario": "synthetic",
        "seed": seed,
        "true_mode": "coupled",
        "identified_mode": "coupled",
        "probes": n // 4,
        "cycles": n,
    }
    return rec.write(out_dir, summary, scene=sc.static(), extra_arrays=extra)
