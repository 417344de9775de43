"""The numpy rasteriser (sim2d/render.py)."""

from __future__ import annotations

import numpy as np

from sim2d import make_env
from sim2d.render import OBSTACLE, render_snapshot


def test_render_rgb_array() -> None:
    env = make_env("pancreas", mode="blocked", seed=0, render_mode="rgb_array")
    img = env.render()
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 5  # organs, adhesion, features, ...
    assert (img == OBSTACLE).all(axis=2).any()
    assert make_env("pancreas").render() is None  # render_mode None


def test_render_follows_the_scene() -> None:
    env = make_env("pancreas", mode="coupled", seed=0, render_mode="rgb_array")
    before = env.render()
    for _ in range(4):
        env.step(np.array([5.0, 0.0]))
    assert not np.array_equal(before, env.render())
    small = render_snapshot(env.scene_snapshot(), bounds=(-10, -40, 100, 60), width=64, height=48)
    assert small.shape == (48, 64, 3)
