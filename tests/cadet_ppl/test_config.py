import pytest

from cadet_ppl.config import CadetConfig, load_config


def test_paper_defaults():
    c = CadetConfig()
    assert (c.entropy_threshold, c.n_initial_probes, c.lambda_b, c.jacobian_window) == (
        0.25,
        10,
        0.4,
        10,
    )
    assert (c.gp_gate_belief, c.gp_gate_count, c.n_candidates) == (0.85, 5, 12)
    assert (c.probe_magnitude_mm, c.settle_error_mm, c.settle_command_mm, c.settle_cycles) == (
        5.0,
        5.0,
        0.6,
        20,
    )
    assert c.transition_epsilon == 0.0 and c.policy == "eig"


@pytest.mark.parametrize(
    "field,value",
    [
        ("lambda_b", 1.0),
        ("lambda_b", 0.0),
        ("policy", "greedy"),
        ("n_initial_probes", 0),
        ("entropy_threshold", float("nan")),
        ("u_max_mm", -1.0),
        ("planner", "cplex"),
        ("target_noise_source", "oracle"),
        ("target_noise_floor_mm", 0.0),
        ("belief_min_action_mm", -0.1),
        ("control_weight_scale", "relative"),
        ("excite_coupling", "yes"),
        ("jacobian_min_pairs", 0),
        ("planner_time_budget_s", -0.05),
        ("planner_time_budget_s", float("inf")),
        ("planner_time_budget_s", True),
        ("planner_time_budget_s", "0.05"),
        ("release_motion_mm", -1.0),
        ("release_motion_mm", float("nan")),
        ("release_motion_mm", "1.8"),
    ],
)
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CadetConfig(**{field: value})


def test_toml_roundtrip_and_errors(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[controller]\nlambda_b = 0.6\npolicy = 'mi'\n")
    c = load_config(f)
    assert c.lambda_b == 0.6 and c.policy == "mi"
    f.write_text("[controller]\nlamda_b = 0.6\n")
    with pytest.raises(ValueError, match="lamda_b"):
        load_config(f)
    f.write_text("[controller\nlambda_b = 0.6\n")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_config(f)


def test_paper_preset_matches_its_toml():
    from pathlib import Path

    toml = Path(__file__).resolve().parents[2] / "examples" / "paper.toml"
    assert load_config(toml) == CadetConfig.paper()
    assert CadetConfig.paper().belief_min_action_mm == 0.0
    assert CadetConfig.paper(lambda_b=0.6).lambda_b == 0.6


def test_numpy_scalars_become_python_numbers():
    """A numpy scalar is a number of its kind (turned into the Python one); a bool
    or a float is not an integer field's value."""
    import numpy as np

    c = CadetConfig(lambda_b=np.float32(0.5), n_initial_probes=np.int64(12))
    assert type(c.lambda_b) is float and c.lambda_b == 0.5
    assert type(c.n_initial_probes) is int and c.n_initial_probes == 12
    for name, value in (("n_initial_probes", np.float64(10.0)), ("u_max_mm", np.bool_(True))):
        with pytest.raises(ValueError, match=name):
            CadetConfig(**{name: value})
