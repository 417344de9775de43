"""dvrk.toml loading and validation."""

from __future__ import annotations

from pathlib import Path

import pytest

from cadet_ppl.dvrk.config import (
    DvrkConfig,
    SafetyConfig,
    dvrk_config_from_mapping,
    load_dvrk_config,
)

EXAMPLE = """
arm = "PSM2"
control_period_s = 0.05
[streamer]
client_port = 0
rate_hz = 200.0
[safety]
max_increment_m = 0.005
workspace_min_m = [-0.1, -0.1, -0.2]
workspace_max_m = [0.1, 0.1, 0.0]
[hand_eye]
base_from_camera = [[0, -1, 0, 0.01], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
[features]
source = "video"
video = "0"
proxy_region_px = [0, 0, 10, 10]
desired_target_mm = [1.0, 2.0]
[fake]
enabled = true
loss = 0.2
"""


def test_load_example(tmp_path: Path) -> None:
    path = tmp_path / "dvrk.toml"
    path.write_text(EXAMPLE)
    cfg = load_dvrk_config(path)
    assert cfg.arm == "PSM2" and cfg.streamer.rate_hz == 200.0 and cfg.fake.loss == 0.2
    assert cfg.safety.workspace_max_m == (0.1, 0.1, 0.0)
    assert cfg.hand_eye.base_from_camera[0] == (0, -1, 0, 0.01)
    assert cfg.features.desired_target_mm == (1.0, 2.0)
    assert cfg.u_max_mm == pytest.approx(5.0 / 2**0.5)
    assert DvrkConfig() == dvrk_config_from_mapping({})


@pytest.mark.parametrize(
    "data, match",
    [
        ({"arms": "PSM1"}, "unknown field"),
        ({"safety": {"u_max": 1}}, r"\[safety\]: unknown field"),
        ({"control_period_s": -1}, "DvrkConfig.control_period_s"),
        ({"streamer": {"client_port": 70000}}, "StreamerConfig.client_port"),
        (
            {"safety": {"workspace_min_m": [0, 0, 0], "workspace_max_m": [1, 1, 0]}},
            "SafetyConfig.workspace_max_m",
        ),
        ({"safety": {"workspace_min_m": [0, 0]}}, "SafetyConfig.workspace_min_m"),
        (
            {
                "hand_eye": {
                    "base_from_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
                }
            },
            "HandEyeConfig.base_from_camera",
        ),
        ({"features": {"source": "sam"}}, "FeatureConfig.source"),
        ({"fake": {"loss": 1.0}}, "FakeConfig.loss"),
        ({"action_dim": 4}, "DvrkConfig.action_dim"),
        ({"safety": []}, "expected a table"),
        # wrong types name the table and the field
        ({"fake": {"loss": "0.1"}}, r"\[fake\]: FakeConfig\.loss='0\.1': expected a probability"),
        ({"fake": {"latency_s": "0"}}, r"\[fake\]: FakeConfig\.latency_s"),
        ({"fake": {"seed": "x"}}, r"\[fake\]: FakeConfig\.seed='x': expected an integer"),
        ({"fake": {"seed": -1}}, r"\[fake\]: FakeConfig\.seed"),
        ({"fake": {"enabled": "yes"}}, r"\[fake\]: FakeConfig\.enabled"),
        ({"streamer": {"client_host": 5}}, r"\[streamer\]: StreamerConfig\.client_host=5"),
        ({"features": {"seed": 1.5}}, r"\[features\]: FeatureConfig\.seed"),
        ({"features": {"scenario": 3}}, r"\[features\]: FeatureConfig\.scenario"),
        ({"hand_eye": {"base_from_camera": [[1, 0], [0]]}}, "HandEyeConfig.base_from_camera"),
    ],
)
def test_bad_values_name_the_field(data: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dvrk_config_from_mapping(data)


def test_malformed_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("arm = ")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_dvrk_config(bad)
    with pytest.raises(ValueError, match="cannot read"):
        load_dvrk_config(tmp_path / "missing.toml")
    assert SafetyConfig().max_increment_m == 0.0075
