"""The firmware's telemetry channels: every JSON Schema in one place, and the per-cycle publisher.

`channel_schemas` is the one owner of every firmware channel's schema (the app's, the
executive's and the mode machine's): producers declare from it and log tools import it.
Every schema uses only shapes that Foxglove, Lichtblick and PlotJuggler parse: objects with
declared properties, arrays of numbers or of objects; no maps, no nested arrays, no nullable
unions. docs/topics.md lists every topic with fields, units, rate and producer.

Messages are plain dicts reused cycle after cycle (the telemetry sink consumes them before
`publish` returns); each component fills its own message (`fill_msg`), the publisher only
calls them, so it knows nothing of the firmware's internals.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

from firmware.executive import NONDETERMINISTIC as EXECUTIVE_NONDETERMINISTIC
from firmware.executive import TOPIC as EXECUTIVE_TOPIC
from firmware.executive import executive_schema
from firmware.modes import TOPIC as MODE_TOPIC
from firmware.modes import mode_schema
from firmware.telemetry import Telemetry, array_of, boolean, integer, number, obj, string
from hal.health import BusHealth, NodeHealth

IMU_TOPIC = "/fw/imu"
_V6 = array_of(number(), 6)


def _vec(desc: str, n: int = 6) -> dict:
    return array_of(number(), n, desc)


def _counter_schema(cls: type, description: str, **keys: dict) -> dict:
    """An object of the dataclass's numeric counters (ints, bools as 0/1), plus `keys`."""
    props = dict(keys)
    for f in fields(cls):
        if f.type in ("int", "bool", int, bool):
            props[f.name] = number(f"{f.name} (count; booleans as 0/1)")
    return obj(description, **props)


def counter_names(cls: type) -> tuple[str, ...]:
    """The numeric counters of a hal health dataclass, in field order (the /fw/hal fields)."""
    return tuple(f.name for f in fields(cls) if f.type in ("int", "bool", int, bool))


def hal_schema() -> dict:
    """JSON Schema of "/fw/hal": HAL counters per bus and per node, as arrays of objects."""
    return obj(
        "HAL counters per bus and node (cumulative)",
        buses=array_of(_counter_schema(BusHealth, "one bus's counters",
                                       bus=string("bus name")), description="per bus"),
        nodes=array_of(_counter_schema(NodeHealth, "one node's counters",
                                       bus=string("bus name"), node=integer("node id")),
                       description="per node, bus by bus"),
    )


def channel_schemas(n_legs: int, use_imu: bool) -> dict[str, tuple[dict, tuple[str, ...]]]:
    """Every firmware channel: topic -> (JSON Schema, nondeterministic top-level fields)."""
    out = {t: (s, NONDETERMINISTIC.get(t.split("/")[-1], ()))
           for t, s in schemas(n_legs, use_imu).items()}
    out[MODE_TOPIC] = (mode_schema(), ())
    out[EXECUTIVE_TOPIC] = (executive_schema(), EXECUTIVE_NONDETERMINISTIC)
    return out


def schemas(n_legs: int, use_imu: bool) -> dict[str, dict]:
    """The topics the firmware app declares itself (`channel_schemas` adds the executive's and
    the mode machine's)."""
    out: dict[str, dict] = {}
    for i in range(n_legs):
        out[f"/fw/leg{i}/estimate"] = obj(
            f"leg {i}: state estimate in the leg base frame A",
            pose=_vec("x, y, z [m], roll, pitch, yaw [rad] of B in A"),
            twist=_vec("v [m/s], omega [rad/s] in A"),
            strut_lengths=_vec("encoder strut lengths [m]"),
            strut_forces=_vec("load-cell strut forces [N], + pushes"),
            wrench_ext=_vec("external wrench at B's origin: force [N], moment [N m], filtered"),
            support_force=number("support force along A's Z [N], + ground pushes up"),
            fk_iterations=integer("Newton-Raphson iterations"),
            fk_status=string("converged | not_converged | singular | sensors_invalid | none"),
            valid=boolean("estimate usable this cycle"),
        )
        out[f"/fw/leg{i}/control"] = obj(
            f"leg {i}: references, commands and controller status",
            controller=string("mpc | pi"),
            outer=string("adaptive | constant | off"),
            ref=_vec("mission reference pose incl. impedance Z offset [m, rad]"),
            command=_vec("strut force commands [N]"),
            mpc_status=string("piqp status name, or 'none'"),
            mpc_iterations=integer("QP iterations"),
            mpc_solve_time_s=number("QP solve time [s] (wall clock: nondeterministic)"),
            mpc_cost=number("QP objective"),
            mpc_slack=number("output-limit slack sigma [m|rad]"),
            fallback=boolean("the fallback command was used this cycle"),
            z_offset=number("Z offset of the reference [m]: impedance (force-tracking leg) or "
                             "levelling (pose-holding leg)"),
            f_target=number("support force target [N]"),
            f_correction=number("body-attitude correction added to the target (IMU) [N]"),
            f_xy=array_of(number(), 2, "yaw-damping X, Y force added on the plate (IMU) [N]"),
            f_meas=number("estimated support force [N]"),
            imp_e=number("impedance position state e [m]"),
            imp_e_dot=number("impedance velocity state [m/s]"),
            imp_w=number("adaptive term w [m/s]"),
        )
    if use_imu:
        out[IMU_TOPIC] = obj(
            "body IMU as the firmware sees it",
            gyro=_vec("angular rate in R [rad/s]", 3),
            accel=_vec("specific force in R [m/s^2]", 3),
            roll=number("complementary-filter roll [rad]"),
            pitch=number("complementary-filter pitch [rad]"),
            valid=boolean("IMU reading valid"),
        )
    out["/fw/hal"] = hal_schema()
    return out


NONDETERMINISTIC: dict[str, tuple[str, ...]] = {"control": ("mpc_solve_time_s",)}
"""Fields whose values depend on wall time, by the last path element of their topic."""


@dataclass
class Channel:
    """One published topic: its reused message, who fills it, and every how many ticks."""

    topic: str
    msg: dict
    fill: Callable[[dict], object]
    every: int = 1


class CyclePublisher:
    """Publishes its channels each due tick; each component fills its own message."""

    def __init__(self, telemetry: Telemetry, channels: Sequence[Channel]) -> None:
        self._tel = telemetry
        self._channels = tuple(channels)

    def publish(self, tick: int, now: int) -> None:
        tel = self._tel
        for ch in self._channels:
            if tick % ch.every == 0:
                ch.fill(ch.msg)
                tel.publish(ch.topic, now, ch.msg)


class HalCounters:
    """Fills "/fw/hal" from the HAL receivers' public health counters (messages preallocated)."""

    _BUS = counter_names(BusHealth)
    _NODE = counter_names(NodeHealth)

    def __init__(self, receivers: Sequence[tuple[str, object]]) -> None:
        self._buses = []
        self._nodes = []
        for name, rx in receivers:
            self._buses.append((rx.bus_health, {"bus": name, **dict.fromkeys(self._BUS, 0.0)}))
            for nid, h in rx.health.items():
                self._nodes.append((h, {"bus": name, "node": int(nid),
                                        **dict.fromkeys(self._NODE, 0.0)}))
        self._bus_msgs = [m for _, m in self._buses]
        self._node_msgs = [m for _, m in self._nodes]

    def fill(self, msg: dict) -> None:
        for src, m in self._buses:
            for k in self._BUS:
                m[k] = float(getattr(src, k))
        for src, m in self._nodes:
            for k in self._NODE:
                m[k] = float(getattr(src, k))
        msg["buses"] = self._bus_msgs
        msg["nodes"] = self._node_msgs
