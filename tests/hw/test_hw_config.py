"""Cell configuration: shipped TOML = dataclass defaults, strict keys, named-field errors."""

from __future__ import annotations

import pytest

from hw.config import CartesianConfig, CellConfig, IKConfig, JointLimits, load_cell_config
from hw.errors import ConfigError
from hw.ur5e import UR5eConfig


def test_shipped_toml_equals_dataclass_defaults():
    assert load_cell_config() == CellConfig()


def test_user_toml_overrides_one_value(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text("[container.base_T_container]\nxyz_m = [0.4, 0.0, 0.02]\n[safety]\nmax_duration_s = 20.0\n")
    cell = load_cell_config(p)
    assert cell.container.base_T_container.xyz_m == (0.4, 0.0, 0.02)
    assert cell.safety.max_duration_s == 20.0
    assert cell.tool == CellConfig().tool


def test_unknown_key_is_an_error_naming_it(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text("[safety]\nmax_tcp_sped_mps = 0.1\n")
    with pytest.raises(ConfigError, match=r"\[cell.safety\] has unknown key\(s\) \['max_tcp_sped_mps'\]"):
        load_cell_config(p)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: CartesianConfig(max_jerk_mps3=-1.0), "CartesianConfig.max_jerk_mps3 must be finite and > 0"),
        (lambda: JointLimits(velocity_radps=(1.0,) * 5), "velocity_radps must be 6 finite numbers"),
        (lambda: IKConfig(max_iterations=0), "max_iterations must be an integer >= 1"),
        (lambda: CellConfig(control_rate_hz=0.0), "control_rate_hz must be finite and > 0"),
        (lambda: UR5eConfig(host="x", servo_gain=50.0), r"servo_gain must be in \[100.0, 2000.0\], got 50.0"),
        (lambda: UR5eConfig(host="x", servo_lookahead_time_s=0.5), "servo_lookahead_time_s must be in"),
        (lambda: UR5eConfig(host=""), "host must be a non-empty"),
        (lambda: UR5eConfig(host="x", motion="speedj"), "motion must be 'servoj' or 'movej'"),
    ],
)
def test_bad_values_name_the_field_and_range(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
