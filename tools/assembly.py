"""Run assembly: the one `--set` router and the one typed plan of a run, shared by every verb.

`wheelleg run`, `deploy`, `plant-serve`, `bench`, `reproduce` (and replay, faults, sweeps) build
what they run here, so a key means the same thing in every verb and a mission is built once.

`--set KEY=VALUE` routing: `plant.KEY` → plant/robot.toml, `hal.KEY` → hal/hal.toml,
`scenario.KEY` → the scenario's options (tools/scenarios/scenarios.toml), any other key →
firmware/params.toml. A verb that has no such file refuses the key (one line). Order of
application, later wins: the file, the scenario's `firmware_overrides` / the profile's
`hal_overrides`, the user's `--set`. Every override passes the same validation as its file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.app import FirmwareConfig
from firmware.leg_controller import CONTROLLERS
from firmware.params import DEFAULT_PATH as FIRMWARE_PARAMS
from firmware.params import FirmwareParams, load_params
from hal.codec import Protocol, load_protocol
from hal.hal_config import DEFAULT_HAL_TOML, HalConfig, load_hal_config
from plant.params import DEFAULT_PATH as PLANT_PARAMS
from plant.params import RobotParams, load_robot
from tools.errors import UsageError
from tools.profiles import Profile, load_profile
from tools.scenarios import get_scenario
from tools.scenarios.base import SCENARIOS_TOML, Scenario, Setup

SECTIONS = ("firmware", "plant", "hal", "scenario")
LEG_BUSES = ("leg0", "leg1", "leg2", "leg3")
BODY_BUS = "body"
MAX_DURATION_S = 1e6
"""Longer than any mission (11.6 days): a bigger value is a typo, and its ns overflow no int64."""


@dataclass(frozen=True)
class Overrides:
    """`--set` strings as given (`text`) and routed to the file each changes (prefix removed)."""

    text: tuple[str, ...] = ()
    firmware: tuple[str, ...] = ()
    plant: tuple[str, ...] = ()
    hal: tuple[str, ...] = ()
    scenario: tuple[str, ...] = ()


def route_overrides(
    texts: Sequence[str], *, verb: str = "run", accepts: Sequence[str] = SECTIONS
) -> Overrides:
    """Route `KEY=VALUE` strings (module docstring); a section `verb` lacks is a `UsageError`."""
    routed: dict[str, list[str]] = {s: [] for s in SECTIONS}
    for text in texts:
        key, eq, _ = text.partition("=")
        if not eq or not key.strip():
            raise UsageError(f"--set {text}: expected KEY=VALUE")
        head, _, rest = key.strip().partition(".")
        section = head if head in ("plant", "hal", "scenario") and rest else "firmware"
        if section not in accepts:
            raise UsageError(f"--set {text}: {verb} has no {section} settings "
                             f"(it takes: {', '.join(accepts)})")
        routed[section].append(text.split(".", 1)[1] if section != "firmware" else text)
    return Overrides(tuple(texts), **{s: tuple(v) for s, v in routed.items()})


def check_duration(duration_s: float, flag: str = "--duration") -> float:
    """A finite, positive duration no longer than `MAX_DURATION_S` (s)."""
    if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_DURATION_S):
        raise UsageError(f"{flag} must be positive, finite and at most {MAX_DURATION_S:g} s "
                         f"(got {duration_s})")
    return duration_s


def check_seed(seed: int) -> int:
    """A seed numpy accepts: a non-negative integer."""
    if seed < 0:
        raise UsageError(f"--seed must be a non-negative integer (got {seed})")
    return seed


def bus_names(n_legs: int, has_imu: bool) -> tuple[str, ...]:
    """The buses of a set-up: one per leg, and the body bus when there is an IMU."""
    return LEG_BUSES[:n_legs] + ((BODY_BUS,) if has_imu else ())


@dataclass(frozen=True)
class RunPlan:
    """One run resolved against its scenario, profile and every parameter file (after --set)."""

    scenario: Scenario
    controller: str
    overrides: Overrides
    setup: Setup
    profile: Profile
    params: FirmwareParams
    hal: HalConfig
    protocol: Protocol
    options_doc: dict[str, Any]
    duration_s: float

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def has_imu(self) -> bool:
        """The whole robot carries the IMU; the single-leg rig has none."""
        return self.setup.plant == "robot"

    @property
    def buses(self) -> tuple[str, ...]:
        return bus_names(len(self.setup.missions), self.has_imu)

    @property
    def n_ticks(self) -> int:
        return round(self.duration_s * 1e9) // self.profile.period_ns

    def robot(self) -> RobotParams:
        """The true robot (plant/robot.toml after `plant.` overrides); lockstep and plant-serve."""
        robot = load_robot(None, self.overrides.plant)
        check_substep(robot, self.profile)
        return robot

    def firmware_config(self) -> FirmwareConfig:
        """The firmware's run configuration, derived from the profile and the mission."""
        return FirmwareConfig(
            period_ns=self.profile.period_ns,
            actuation_delay_ns=self.profile.actuation_delay_ns,
            missions=self.setup.missions,
            use_imu=self.has_imu,
            enable_at_ns=round(self.setup.enable_at_s * 1e9),
        )

    def metadata(self) -> dict[str, str]:
        """The run's own entries of the log's `run` metadata (beside the recorder's)."""
        return {
            "controller": self.controller,
            "profile": self.profile.name,
            "duration_s": repr(self.duration_s),
            "scenario_options": json.dumps(json.loads(json.dumps(self.options_doc, default=str))),
            "scenario_context": json.dumps(self.setup.context),
        }

    def attachments(self, *, with_plant: bool = True) -> list[tuple[str, bytes, str]]:
        """The files the run was built from, attached to its log (the plant's only with one)."""
        out = [
            ("scenarios.toml", SCENARIOS_TOML.read_bytes(), "application/toml"),
            ("firmware_params.toml", FIRMWARE_PARAMS.read_bytes(), "application/toml"),
        ]
        if with_plant:
            out.append(("robot.toml", PLANT_PARAMS.read_bytes(), "application/toml"))
        out += [
            ("hal.toml", DEFAULT_HAL_TOML.read_bytes(), "application/toml"),
            ("wheelleg.dbc", self.protocol.dbc_text.encode(), "text/x-dbc"),
        ]
        return out


def plan_run(
    scenario: str,
    controller: str = "mpc",
    overrides: Sequence[str] | Overrides = (),
    duration_s: float | None = None,
    extra_scenario_options: Sequence[str] = (),
    *,
    verb: str = "run",
) -> RunPlan:
    """Route the overrides, load and validate every file, build the scenario's set-up."""
    if controller not in CONTROLLERS:
        raise UsageError(f"--controller must be mpc or pi (got '{controller}')")
    over = overrides if isinstance(overrides, Overrides) else route_overrides(overrides, verb=verb)
    scen = get_scenario(scenario)
    scen_over = [*extra_scenario_options, *over.scenario]
    doc = scen.options_doc(scen_over)
    profile = load_profile(str(doc.get("profile", "hardware")))
    fw_over = [*doc.get("firmware_overrides", []), *over.firmware]
    params = load_params(None, fw_over, period_s=profile.period_s, hardware=scen.plant)
    protocol = load_protocol()
    check_force_limit(params, protocol)
    hal_cfg = load_hal_config(None, [*profile.hal_overrides, *over.hal])
    mpc = params.controllers.mpc
    robot = load_robot(None, over.plant)
    ctx = {
        "controller": controller,
        "geometry": params.geometry,
        "plate": params.plate,
        "force_limit_n": float(min(-mpc.u_min_n, mpc.u_max_n)),
        # what ground the true robot can roll over (tools/scenarios/speed_bumps.py)
        "max_slope": robot.contact.friction_coeff,
        "max_height_m": robot.strut.max_length_m - robot.strut.min_length_m,
        "wheel_radius_m": robot.wheel.radius_m,  # how far ahead a wheel meets a terrain feature
    }
    setup = scen.build(scen.options(scen_over), ctx)
    if setup.profile != profile.name:
        raise UsageError(f"scenario '{scen.name}': set-up profile {setup.profile} is not the "
                         f"option's {profile.name}")
    duration = check_duration(setup.duration_s if duration_s is None else duration_s)
    if round(duration * 1e9) < profile.period_ns:
        raise UsageError(f"--duration {duration:g} s is shorter than one control period "
                         f"({profile.period_s:g} s, {profile.name} profile)")
    return RunPlan(scen, controller, over, setup, profile, params, hal_cfg, protocol, doc,
                   duration)


def check_force_limit(params: FirmwareParams, protocol: Protocol) -> None:
    """The hardware's strut force limit must fit the bus: the command signal carries it and the
    load-cell signal reads it (hal/wheelleg.dbc force_cmd, strut_force)."""
    cyl = protocol.cylinders[0]
    lim = params.controllers.mpc.u_max_n
    for kind, name in (("RPDO", "force_cmd"), ("TPDO", "strut_force")):
        sig = protocol.node_message(cyl, kind).spec.signal(name)
        if not (sig.minimum <= -lim and lim <= sig.maximum):
            raise UsageError(f"drives.{params.hardware}.force_limit_n = {lim:g} N is beyond the "
                             f"bus's {name} range [{sig.minimum:g}, {sig.maximum:g}] N "
                             f"(hal/wheelleg.dbc)")


def check_substep(robot: RobotParams, profile: Profile) -> None:
    """The plant's substep must divide the control period (the SYNC falls on a substep)."""
    if profile.period_ns % robot.substep_ns:
        raise UsageError(f"plant substep {robot.substep_ns} ns does not divide the "
                         f"{profile.name} profile's period {profile.period_ns} ns")


def check_writable(path: Path, flag: str = "--out") -> None:
    """`path` can be written: not a folder, its folder exists or is created now."""
    if path.is_dir():
        raise UsageError(f"{flag} {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{flag} {path}: cannot create folder: {e.strerror}") from None
