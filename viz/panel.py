"""The viewer's side panel: belief, entropy and error plots, phase, playback, live controls.

Belief bars, the 2-simplex trajectory and the status table are small inline
HTML/SVG blocks (one message per update, no extra client code); entropy and
shape error are uPlot charts with a numeric time axis. Element ids
(``cadet-status``, ``cadet-belief``, ``cadet-simplex``) make the panel
checkable from a browser's DOM.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .simplex import MODE_COLORS, MODE_NAMES, VERTICES, simplex_xy
from .timeline import backend_name, kind_name

SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")
MAX_PLOT_POINTS = 1500
PHASE_COLORS = {"probe": "#f28e2b", "task": "#2ca02c", "hold": "#7f7f7f"}


def _fmt(x: Any, spec: str = ".3f") -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x)) if x is not None else "-"
    return "-" if not math.isfinite(v) else format(v, spec)


def belief_bars_html(belief: Sequence[float]) -> str:
    """Three horizontal bars, one per mode, as inline SVG."""
    rows = []
    for k, (name, color) in enumerate(zip(MODE_NAMES, MODE_COLORS)):
        v = float(belief[k]) if k < len(belief) and math.isfinite(float(belief[k])) else 0.0
        w = max(0.0, min(1.0, v)) * 150
        y = 4 + 22 * k
        rows.append(
            f'<text x="0" y="{y + 13}" font-size="12">{name}</text>'
            f'<rect x="72" y="{y}" width="150" height="16" fill="#eee"/>'
            f'<rect class="cadet-bar" x="72" y="{y}" width="{w:.1f}" height="16" '
            f'fill="{color}"/><text x="226" y="{y + 13}" font-size="12">{v:.2f}</text>'
        )
    return (
        f'<svg id="cadet-belief" width="100%" viewBox="0 0 262 70" '
        f'xmlns="http://www.w3.org/2000/svg">{"".join(rows)}</svg>'
    )


def simplex_html(belief: NDArray[Any], max_points: int = 400) -> str:
    """The belief trajectory on the 2-simplex (start: green circle, now: red square)."""
    size, pad = 200.0, 14.0

    def px(xy: NDArray[Any]) -> NDArray[Any]:
        return np.stack([pad + xy[:, 0] * size, pad + (VERTICES[1, 1] - xy[:, 1]) * size], -1)

    tri = px(VERTICES)
    parts = [
        f'<polygon points="{" ".join(f"{x:.1f},{y:.1f}" for x, y in tri)}" '
        f'fill="#fafafa" stroke="#555" stroke-width="1"/>'
    ]
    for (x, y), name, color, dy in zip(tri, ("D", "C", "B"), MODE_COLORS, (13, -4, 13)):
        parts.append(
            f'<text x="{x:.1f}" y="{y + dy:.1f}" font-size="11" fill="{color}" '
            f'text-anchor="middle">{name}</text>'
        )
    xy = simplex_xy(belief) if len(belief) else np.zeros((0, 2))
    xy = xy[np.isfinite(xy).all(axis=1)]
    if xy.shape[0] > max_points:
        xy = xy[np.linspace(0, xy.shape[0] - 1, max_points).astype(int)]
    if xy.shape[0]:
        p = px(xy)
        parts.append(
            f'<polyline class="cadet-traj" points="'
            f'{" ".join(f"{x:.1f},{y:.1f}" for x, y in p)}" fill="none" '
            f'stroke="#444" stroke-width="1.2"/>'
        )
        parts.append(f'<circle cx="{p[0, 0]:.1f}" cy="{p[0, 1]:.1f}" r="4" fill="#2ca02c"/>')
        parts.append(
            f'<rect x="{p[-1, 0] - 4:.1f}" y="{p[-1, 1] - 4:.1f}" width="8" '
            f'height="8" fill="#d62728"/>'
        )
    h = VERTICES[1, 1] * size + 2 * pad + 4
    return (
        f'<svg id="cadet-simplex" width="100%" viewBox="0 0 {size + 2 * pad:.0f} {h:.0f}" '
        f'style="max-width:230px;display:block;margin:auto" '
        f'xmlns="http://www.w3.org/2000/svg">{"".join(parts)}</svg>'
    )


def status_html(info: dict[str, Any], i: int, n: int, summary: dict[str, Any], live: bool) -> str:
    phase = str(info.get("phase") or kind_name(info.get("kind")))
    color = PHASE_COLORS.get(phase, "#333")
    rows = [
        ("source", "live" if live else "replay"),
        ("cycle", f"{i + 1} / {n}" if n else "-"),
        ("t (s)", _fmt(info.get("t"), ".2f")),
        ("phase", f'<b id="cadet-phase" style="color:{color}">{html.escape(phase)}</b>'),
        (
            "backend",
            f'<span id="cadet-backend">{html.escape(backend_name(info.get("backend")))}</span>',
        ),
        ("entropy (nat)", _fmt(info.get("entropy"))),
        ("error (mm)", _fmt(info.get("error"), ".2f")),
    ]
    if info.get("status") not in (None, ""):
        rows.append(("status", html.escape(str(info["status"]))[:40]))
    for key in ("scenario", "true_mode", "identified_mode", "probes"):
        if key in summary and isinstance(summary[key], (str, int, float)):
            rows.append((key.replace("_", " "), html.escape(str(summary[key]))))
    body = "".join(
        f"<tr><td style='padding-right:8px;color:#666'>{k}</td><td>{v}</td></tr>" for k, v in rows
    )
    return f'<table id="cadet-status" style="font-size:12px">{body}</table>'


def _decimate(arrs: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    n = arrs["t"].shape[0]
    if n <= MAX_PLOT_POINTS:
        return arrs
    idx = np.linspace(0, n - 1, MAX_PLOT_POINTS).astype(int)
    return {k: v[idx] for k, v in arrs.items()}


class Panel:
    """Builds the GUI once; ``show(...)`` updates it. Callbacks are wired by the viewer."""

    def __init__(
        self,
        server: Any,
        *,
        live: bool,
        entropy_threshold: float = 0.25,
        scenarios: Sequence[str] = (),
        modes: Sequence[str] = (),
        policies: Sequence[str] = (),
    ) -> None:
        import viser.uplot as up

        gui = server.gui
        self.live = live
        self.entropy_threshold = entropy_threshold
        self.status = gui.add_html(status_html({}, 0, 0, {}, live))
        with gui.add_folder("Mode belief"):
            self.bars = gui.add_html(belief_bars_html((math.nan,) * 3))
            self.simplex = gui.add_html(simplex_html(np.zeros((0, 3))))
        x_scale: dict[str, up.Scale] = {"x": {"time": False, "auto": True}}
        with gui.add_folder("Entropy and shape error"):
            self.entropy_plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1), np.full(1, entropy_threshold)),
                (
                    {"label": "t (s)"},
                    {"label": "H(b) (nat)", "stroke": "#1f77b4", "width": 2},
                    {"label": "H_th", "stroke": "#999", "dash": [4, 4], "width": 1},
                ),
                scales=x_scale,
                title="Belief entropy",
                aspect=1.6,
            )
            self.error_plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1)),
                ({"label": "t (s)"}, {"label": "e (mm)", "stroke": "#d62728", "width": 2}),
                scales=x_scale,
                title="Shape error",
                aspect=1.6,
            )
        with gui.add_folder("Playback"):
            row = gui.add_button_group("Transport", ("Play", "Pause", "◀ Step", "Step ▶"))
            self.transport = row
            self.scrub = gui.add_slider("Cycle", min=0, max=1, step=1, initial_value=0)
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1")
            self.follow = gui.add_checkbox("Follow live", initial_value=live, visible=live)
        self.scenario = self.mode = self.policy = self.restart = None
        if live and (scenarios or modes or policies):
            with gui.add_folder("Live run"):
                if scenarios:
                    self.scenario = gui.add_dropdown("Scenario", tuple(scenarios))
                if modes:
                    self.mode = gui.add_dropdown("Mode", tuple(modes))
                if policies:
                    self.policy = gui.add_dropdown("Policy", tuple(policies))
                self.restart = gui.add_button("Restart", color="red")
        self._last_html: dict[str, str] = {}

    def _set_html(self, handle: Any, key: str, content: str) -> None:
        if self._last_html.get(key) != content:
            handle.content = content
            self._last_html[key] = content

    def show_frame(self, info: dict[str, Any], i: int, n: int, summary: dict[str, Any]) -> None:
        """Status and belief bars for cycle ``i`` (of ``n``)."""
        self._set_html(self.status, "status", status_html(info, i, n, summary, self.live))
        self._set_html(self.bars, "bars", belief_bars_html(info.get("belief", (math.nan,) * 3)))

    def show_simplex(self, belief_hist: NDArray[Any]) -> None:
        """The belief trajectory up to the shown cycle."""
        self._set_html(self.simplex, "simplex", simplex_html(belief_hist))

    def show_plots(self, arrs: dict[str, NDArray[Any]]) -> None:
        if arrs["t"].shape[0] == 0:
            return
        self.show_simplex(arrs["belief"])
        a = _decimate(arrs)
        self.entropy_plot.data = (
            a["t"],
            a["entropy"],
            np.full_like(a["t"], self.entropy_threshold),
        )
        self.error_plot.data = (a["t"], a["error"])

    def set_length(self, n: int) -> None:
        new_max = max(1, n - 1)
        if self.scrub.max != new_max:
            self.scrub.max = new_max

    def selection(self) -> dict[str, str | None]:
        return {
            "scenario": None if self.scenario is None else self.scenario.value,
            "mode": None if self.mode is None else self.mode.value,
            "policy": None if self.policy is None else self.policy.value,
        }

    def on_transport(self, cb: Callable[[str], None]) -> None:
        @self.transport.on_click
        def _(event: Any) -> None:
            cb(str(event.target.value))
