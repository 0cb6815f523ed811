"""The firmware's telemetry topics: their JSON Schemas and the per-cycle publisher.

docs/topics.md lists every topic with fields, units, rate and producer. Messages are plain dicts
reused cycle after cycle (the telemetry sink consumes them before `publish` returns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware.telemetry import array_of, boolean, integer, map_of, number, obj, string

if TYPE_CHECKING:
    from firmware.app import Firmware

_V6 = array_of(number(), 6)


def _vec(desc: str, n: int = 6) -> dict:
    return array_of(number(), n, desc)


def schemas(n_legs: int, use_imu: bool) -> dict[str, dict]:
    """Every topic the firmware app declares (the executive and mode machine declare their own)."""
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
            z_offset=number("impedance Z offset of the reference [m]"),
            f_target=number("support force target [N]"),
            f_correction=number("body-attitude correction added to the target (IMU) [N]"),
            f_xy=array_of(number(), 2, "yaw-damping X, Y force added on the plate (IMU) [N]"),
            f_meas=number("estimated support force [N]"),
            imp_e=number("impedance position state e [m]"),
            imp_e_dot=number("impedance velocity state [m/s]"),
            imp_w=number("adaptive term w [m/s]"),
        )
    if use_imu:
        out["/fw/imu"] = obj(
            "body IMU as the firmware sees it",
            gyro=_vec("angular rate in R [rad/s]", 3),
            accel=_vec("specific force in R [m/s^2]", 3),
            roll=number("complementary-filter roll [rad]"),
            pitch=number("complementary-filter pitch [rad]"),
            valid=boolean("IMU reading valid"),
        )
    out["/fw/hal"] = obj(
        "HAL counters per bus and node (cumulative)",
        buses=map_of(
            map_of(map_of(number())),
            "bus -> node id (or 'bus') -> counter: frames_ok, crc, length, repeated, skipped, "
            "late, early, out_of_range, timeouts, timed_out, ...",
        ),
    )
    return out


NONDETERMINISTIC: dict[str, tuple[str, ...]] = {"control": ("mpc_solve_time_s",)}
"""Fields whose values depend on wall time, by the last path element of their topic."""


class CyclePublisher:
    """Fills the reusable messages from the firmware's state and publishes them each cycle."""

    def __init__(self, fw: Firmware) -> None:
        self._fw = fw
        n = len(fw.controllers)
        self._est_topics = [f"/fw/leg{i}/estimate" for i in range(n)]
        self._ctl_topics = [f"/fw/leg{i}/control" for i in range(n)]
        self._est_msgs = [{} for _ in range(n)]
        self._ctl_msgs = [{} for _ in range(n)]
        self._imu_msg: dict = {}

    def publish(self, tick: int, now: int) -> None:
        fw = self._fw
        tel = fw.telemetry
        for i, (est_s, ctrl) in enumerate(zip(fw.estimators, fw.controllers, strict=True)):
            e = est_s.est
            m = self._est_msgs[i]
            m["pose"] = e.pose.tolist()
            m["twist"] = e.twist.tolist()
            m["strut_lengths"] = list(map(float, e.lengths))
            m["strut_forces"] = list(map(float, e.strut_forces))
            m["wrench_ext"] = e.wrench_ext.tolist()
            m["support_force"] = e.support_force
            m["fk_iterations"] = e.fk_iterations
            m["fk_status"] = e.fk_status
            m["valid"] = e.valid
            tel.publish(self._est_topics[i], now, m)
            c = self._ctl_msgs[i]
            res = ctrl.last_result
            imp = ctrl.impedance
            c["controller"] = ctrl.kind
            c["outer"] = ctrl.outer
            c["ref"] = ctrl.last_ref.tolist()
            c["command"] = fw.commands[i].tolist()
            c["mpc_status"] = res.status if res is not None else "none"
            c["mpc_iterations"] = res.iterations if res is not None else 0
            c["mpc_solve_time_s"] = res.solve_time_s if res is not None else 0.0
            c["mpc_cost"] = res.cost if res is not None else 0.0
            c["mpc_slack"] = res.slack if res is not None else 0.0
            c["fallback"] = bool(res.fallback) if res is not None else False
            c["z_offset"] = ctrl.z_offset
            c["f_target"] = ctrl.f_target
            c["f_correction"] = ctrl.f_correction
            c["f_xy"] = ctrl.f_xy.tolist()
            c["f_meas"] = e.support_force
            st = imp.state if imp is not None else None
            c["imp_e"] = float(getattr(st, "e", 0.0))
            c["imp_e_dot"] = float(getattr(st, "e_dot", 0.0))
            c["imp_w"] = float(getattr(st, "w", 0.0))
            tel.publish(self._ctl_topics[i], now, c)
        if fw.body_rx is not None:
            r = fw.body_rx.imu.reading
            m = self._imu_msg
            m["gyro"] = r.gyro_radps.tolist()
            m["accel"] = r.accel_mps2.tolist()
            m["roll"] = fw.attitude.roll
            m["pitch"] = fw.attitude.pitch
            m["valid"] = bool(r.valid)
            tel.publish("/fw/imu", now, m)
        if tick % fw.hal_telemetry_every == 0:
            buses = {name: _nodes(rx) for name, rx in zip(fw.leg_names, fw.rx, strict=True)}
            if fw.body_rx is not None:
                buses["body"] = _nodes(fw.body_rx)
            tel.publish("/fw/hal", now, {"buses": buses})


def _nodes(rx) -> dict:
    out = {"bus": {k: float(v) for k, v in rx.bus_health.as_dict().items() if _num(v)}}
    for nid, h in rx.health.items():
        out[str(nid)] = {k: float(v) for k, v in h.as_dict().items() if _num(v)}
    return out


def _num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, str)
