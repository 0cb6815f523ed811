"""hal/hal_config.py: hal/hal.toml read through Table, overrides, unknown keys refused."""

import pytest

from hal.errors import ConfigError
from hal.hal_config import DEFAULT_HAL_TOML, load_hal_config


def test_defaults_load_in_si_and_ns():
    cfg = load_hal_config()
    assert cfg.bitrate_bps == 1_000_000
    assert cfg.timeout_cycles == 3
    assert cfg.heartbeat_period_ns == 100_000_000
    assert cfg.interface == "lockstep"


def test_override_goes_through_the_same_checks():
    assert load_hal_config(overrides=["rx.timeout_cycles=7"]).timeout_cycles == 7
    with pytest.raises(ConfigError, match=r"'rx\.timeout_cycles' must be >= 1"):
        load_hal_config(overrides=["rx.timeout_cycles=0"])
    assert load_hal_config(overrides=["bus.interface=virtual"]).interface == "virtual"
    with pytest.raises(ConfigError, match=r"bus\.interface"):
        load_hal_config(overrides=["bus.interface=socketcan"])


def test_unknown_key_is_refused_with_file_and_key(tmp_path):
    p = tmp_path / "hal.toml"
    p.write_text(DEFAULT_HAL_TOML.read_text().replace("[rx]\n", "[rx]\ntimout_cycles = 3\n"))
    with pytest.raises(ConfigError, match=r"hal.toml: 'rx.timout_cycles' is not a known parameter"):
        load_hal_config(p)


def test_the_sim_backend_is_lockstep_or_virtual_only():
    assert load_hal_config(overrides=["bus.interface=virtual"]).interface == "virtual"
    with pytest.raises(ConfigError, match=r"'bus\.interface' must be one of.*lockstep.*virtual"):
        load_hal_config(overrides=["bus.interface=socketcan"])


def test_plausibility_limits_are_positive_rates_per_signal():
    cfg = load_hal_config(overrides=["plausibility.strut_length=3.5"])
    assert cfg.rate_limit("strut_length") == 3.5 and cfg.rate_limit("accel_x") is None
    with pytest.raises(ConfigError, match=r"'plausibility\.strut_force' must be positive"):
        load_hal_config(overrides=["plausibility.strut_force=0"])
    assert load_hal_config().heartbeat_timeout_ns == 250_000_000
