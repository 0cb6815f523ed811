"""tools/assembly.py: one --set router and one run plan for every verb."""

from __future__ import annotations

import pytest

from firmware.params import DEFAULT_PATH as FIRMWARE_PARAMS
from hal.codec import load_protocol
from hal.errors import ConfigError
from tools.assembly import plan_run, route_overrides
from tools.errors import UsageError
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.reader import open_log


def test_a_key_goes_to_the_file_its_prefix_names():
    o = route_overrides(["mpc.np=3", "plant.sim.gravity_mps2=9.8", "hal.rx.timeout_cycles=4",
                         "scenario.axis=\"y\""])
    assert o.firmware == ("mpc.np=3",)
    assert o.plant == ("sim.gravity_mps2=9.8",)
    assert o.hal == ("rx.timeout_cycles=4",)
    assert o.scenario == ('axis="y"',)
    assert o.text == ("mpc.np=3", "plant.sim.gravity_mps2=9.8", "hal.rx.timeout_cycles=4",
                      "scenario.axis=\"y\"")


@pytest.mark.parametrize("verb, accepts, text, missing", [
    ("deploy", ("firmware", "hal", "scenario"), "plant.sim.gravity_mps2=1", "plant"),
    ("plant-serve", ("plant", "hal"), "mpc.np=3", "firmware"),
    ("plant-serve", ("plant", "hal"), "scenario.axis=1", "scenario"),
])
def test_a_verb_refuses_a_file_it_does_not_have(verb, accepts, text, missing):
    with pytest.raises(UsageError, match=f"{verb} has no {missing} settings"):
        route_overrides([text], verb=verb, accepts=accepts)


def test_the_profile_owns_the_period_and_the_firmware_derives_from_it():
    for name, period_ns in (("leg-bezier", 3_000_000), ("leg-step", 500_000)):
        plan = plan_run(name)
        cfg = plan.firmware_config()
        assert plan.profile.period_ns == cfg.period_ns == period_ns
        assert cfg.actuation_delay_ns == plan.profile.sensor_window_ns + \
            plan.profile.compute_latency_ns
        assert cfg.use_imu is False and plan.buses == ("leg0",)
    robot = plan_run("speed-bumps")
    assert robot.has_imu and robot.buses == ("leg0", "leg1", "leg2", "leg3", "body")


def test_the_bit_rate_is_hals_raised_by_the_profile_and_set_by_the_user():
    assert plan_run("leg-bezier").hal.bitrate_bps == 1_000_000  # hal.toml
    assert plan_run("leg-step").hal.bitrate_bps == 10_000_000  # paper-sim's hal_overrides
    user = plan_run("leg-step", overrides=["hal.bus.bitrate_bps=2000000"])
    assert user.hal.bitrate_bps == 2_000_000  # the user's --set comes last
    with pytest.raises(ConfigError, match=r"bus\.bitrate_bps"):
        plan_run("leg-bezier", overrides=["hal.bus.bitrate_bps=20000000"])


def _first_tpdo_delay_ns(path) -> int:
    """From the first SYNC to the last TPDO answering it, on leg0 (ns)."""
    log = open_log(path)
    frames = [(t, m) for _, t, m in log.decoded(["/can/leg0"])]
    t_sync = next(t for t, m in frames if m["id"] == 0x080)
    after = [t for t, m in frames if t > t_sync and 0x181 <= m["id"] <= 0x186]
    return after[5] - t_sync


def test_set_hal_bus_bitrate_really_changes_the_bus_in_run(tmp_path):
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    run_scenario(RunRequest("leg-bezier", duration_s=0.01, out=fast))
    run_scenario(RunRequest("leg-bezier", duration_s=0.01, out=slow,
                            overrides=["hal.bus.bitrate_bps=250000"]))
    # six 8-byte TPDOs serialised one after the other: four times the bit time, four times later
    assert _first_tpdo_delay_ns(slow) > 3 * _first_tpdo_delay_ns(fast)


def test_the_plant_substep_must_divide_the_runs_period():
    plan = plan_run("leg-step", overrides=["plant.sim.substep_us=300"])  # 0.5 ms profile
    with pytest.raises(UsageError, match="does not divide"):
        plan.robot()
    plan_run("leg-bezier", overrides=["plant.sim.substep_us=300"]).robot()  # 3 ms: fine


def test_the_run_takes_the_force_limit_of_its_scenarios_hardware():
    from hal.config import load_toml

    drives = load_toml(FIRMWARE_PARAMS)["drives"]
    for name, hw in (("leg-step", "rig"), ("leg-bezier", "rig"), ("speed-bumps", "robot")):
        plan = plan_run(name)
        lim = drives[hw]["force_limit_n"]
        assert plan.params.hardware == hw
        assert (plan.params.controllers.mpc.u_min_n, plan.params.controllers.mpc.u_max_n) == \
            (-lim, lim)
    # a limit the bus cannot carry (twice the DBC's force_cmd range) is refused before the run
    proto = load_protocol()
    beyond = 2 * proto.node_message(proto.cylinders[0], "RPDO").spec.signal("force_cmd").maximum
    with pytest.raises(UsageError, match=rf"drives.robot.force_limit_n = {beyond:g} N is beyond "
                                         r"the bus's force_cmd range") as info:
        plan_run("speed-bumps", overrides=[f"drives.robot.force_limit_n={beyond}"])
    assert "\n" not in str(info.value)
