"""The frames a viewer can show: a growing live history or a loaded trial log.

Both expose the same read side (``len``, ``t``, ``entropy``, ``error``,
``belief``, ``kind``, ``backend``, ``scene(i)``, ``info(i)``), so one panel and
one playback cursor serve live and replay viewing.

A *frame* (what ``LiveViewer.publish`` receives once per control cycle) is a
dict with any of: ``t`` (s), ``g``, ``p``, ``u`` (mm), ``kind`` (0/1/2 or
"probe"/"task"/"hold"), ``phase`` (str, shown verbatim; defaults to ``kind``),
``belief`` (3,), ``entropy`` (nat), ``error`` (mm), ``backend`` (str or code),
``status`` (str), ``scene`` (a scene snapshot dict), ``summary`` (dict).
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .scene_adapter import snapshot_from_log

KINDS = ("probe", "task", "hold")
BACKENDS = ("ipopt", "osqp", "codegen", "hold")


def kind_name(kind: Any) -> str:
    if isinstance(kind, str):
        return kind
    try:
        k = int(kind)
    except (TypeError, ValueError):
        return "-"
    return KINDS[k] if 0 <= k < len(KINDS) else "-"


def backend_name(code: Any) -> str:
    if isinstance(code, str):
        return code
    try:
        k = int(code)
    except (TypeError, ValueError):
        return "-"
    return BACKENDS[k] if 0 <= k < len(BACKENDS) else "none"


def _f(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


class LiveTimeline:
    """Frames appended by the controller thread; reads are lock-protected copies.

    ``max_scenes`` bounds memory: older frames keep their scalars but lose
    their scene snapshot (they then show the nearest earlier snapshot kept, or,
    for the oldest frames, the nearest later one).
    """

    def __init__(self, max_scenes: int = 20000) -> None:
        self._lock = threading.Lock()
        self.max_scenes = max_scenes
        self.clear()

    def clear(self) -> None:
        with self._lock:
            self._t: list[float] = []
            self._entropy: list[float] = []
            self._error: list[float] = []
            self._belief: list[tuple[float, float, float]] = []
            self._info: list[dict[str, Any]] = []
            self._scenes: dict[int, dict[str, Any]] = {}
            self.version = 0
        self.summary: dict[str, Any] = {}

    def append(self, frame: dict[str, Any]) -> None:
        """Cheap (a few µs): no copies of arrays, no numpy work beyond the belief."""
        t = _f(frame.get("t", len(self._t)))
        b = frame.get("belief")
        try:
            bt = (
                (float(b[0]), float(b[1]), float(b[2]))
                if b is not None
                else (math.nan, math.nan, math.nan)
            )
        except (TypeError, IndexError, ValueError):
            bt = (math.nan, math.nan, math.nan)
        info = {k: frame.get(k) for k in ("kind", "phase", "backend", "status", "g", "p", "u")}
        with self._lock:
            if self._t and t < self._t[-1]:  # a new trial started: start afresh
                self._t, self._entropy, self._error, self._belief, self._info = [], [], [], [], []
                self._scenes = {}
            i = len(self._t)
            self._t.append(t)
            self._entropy.append(_f(frame.get("entropy")))
            self._error.append(_f(frame.get("error")))
            self._belief.append(bt)
            self._info.append(info)
            scene = frame.get("scene")
            if scene is not None:
                self._scenes[i] = scene
                if len(self._scenes) > self.max_scenes:
                    self._scenes.pop(next(iter(self._scenes)))
            if frame.get("summary"):
                self.summary = dict(frame["summary"])
            self.version += 1

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self, n: int | None = None) -> dict[str, NDArray[np.float64]]:
        with self._lock:
            n = len(self._t) if n is None else min(n, len(self._t))
            return {
                "t": np.asarray(self._t[:n], float),
                "entropy": np.asarray(self._entropy[:n], float),
                "error": np.asarray(self._error[:n], float),
                "belief": np.asarray(self._belief[:n], float).reshape(-1, 3),
            }

    def info(self, i: int) -> dict[str, Any]:
        with self._lock:
            if not self._info:
                return {}
            i = max(0, min(i, len(self._info) - 1))
            out = dict(self._info[i])
            out.update(
                t=self._t[i], entropy=self._entropy[i], error=self._error[i], belief=self._belief[i]
            )
            return out

    def scene(self, i: int) -> dict[str, Any] | None:
        snap: dict[str, Any] | None
        with self._lock:
            if i in self._scenes:
                snap = self._scenes[i]
            else:
                earlier = [k for k in self._scenes if k <= i]
                later = [k for k in self._scenes if k > i]
                near = max(earlier) if earlier else (min(later) if later else None)
                snap = self._scenes[near] if near is not None else None
            info = self._info[i] if 0 <= i < len(self._info) else {}
        if snap is None:
            return None
        out = dict(snap)
        for key, col in (("u", "u"), ("proxy_features", "g"), ("target_features", "p")):
            if info.get(col) is not None and key not in out:
                out[key] = info[col]
        return out


class LogTimeline:
    """A loaded trial (:class:`cadet_ppl.trial_log.TrialLog` or any object with
    ``columns``, ``summary`` and ``scene``) as viewer frames."""

    def __init__(self, log: Any) -> None:
        self.columns: dict[str, NDArray[Any]] = dict(log.columns)
        self.static: dict[str, Any] | None = getattr(log, "scene", None)
        self.summary: dict[str, Any] = dict(getattr(log, "summary", {}) or {})
        self.version = 1
        n = len(self.columns["t"])
        belief = np.asarray(self.columns.get("belief", np.full((n, 3), np.nan)), float)
        self._arrays = {
            "t": np.asarray(self.columns["t"], float),
            "entropy": np.asarray(self.columns.get("entropy", np.full(n, np.nan)), float),
            "error": np.asarray(self.columns.get("error", np.full(n, np.nan)), float),
            "belief": belief.reshape(n, 3),
        }

    def __len__(self) -> int:
        return int(self._arrays["t"].shape[0])

    def arrays(self, n: int | None = None) -> dict[str, NDArray[np.float64]]:
        n = len(self) if n is None else min(n, len(self))
        return {k: v[:n] for k, v in self._arrays.items()}

    def info(self, i: int) -> dict[str, Any]:
        if len(self) == 0:
            return {}
        i = max(0, min(i, len(self) - 1))
        out: dict[str, Any] = {k: self._arrays[k][i] for k in ("t", "entropy", "error")}
        out["belief"] = tuple(self._arrays["belief"][i])
        for k in ("kind", "backend", "status"):
            if k in self.columns:
                out[k] = self.columns[k][i]
        return out

    def scene(self, i: int) -> dict[str, Any] | None:
        if len(self) == 0:
            return None
        i = max(0, min(i, len(self) - 1))
        return snapshot_from_log(self.static, self.columns, i)
