"""The firmware application: HAL drivers, estimators, controllers and the mode logic, one schedule.

`Firmware` is what runs on the robot's controller board and, unchanged, in the lockstep
simulation: it is given python-can buses (one per leg, `leg0..leg{n-1}`, and `body` for the IMU),
a clock and a telemetry sink, and never anything from the plant.

The static schedule (all tasks every tick, in table order within a phase):

| phase   | task        | what it does                                                        |
|---------|-------------|---------------------------------------------------------------------|
| sync    | `sync`      | SYNC on every bus                                                   |
| compute | `hal_rx`    | drain every bus, decode, check E2E/freshness, count (hal/rx.py)     |
| compute | `estimate`  | per leg: FK, twist, external wrench (firmware/estimator.py)         |
| compute | `supervise` | the mode logic below                                                |
| compute | `ctrl<i>`   | per leg: outer impedance + MPC/PI (firmware/leg_controller.py)      |
|         |             | (force-tracking legs: target + IMU attitude correction, attitude.py) |
| write   | `hal_tx`    | per leg: six force commands, FORCE in ACTIVE, BRAKE otherwise       |
| write   | `telemetry` | estimates, commands, MPC status, IMU attitude, HAL counters         |

Mode logic (`supervise`): BOOT → WAIT_SENSORS at the first tick; WAIT_SENSORS → STANDBY once
every expected sensor is valid and every leg's FK converges (→ FAULT naming what is missing after
`modes.wait_sensors_timeout_s`); STANDBY → ACTIVE at the mission's enable time (controllers start
bumplessly from the measured strut forces; force-tracking legs take their current support force as
target, as the paper did); in ACTIVE a timed-out node, `supervisor.fk_fault_cycles` failed FK
solves in a row or `supervisor.fallback_fault_cycles` MPC fallbacks in a row → FAULT. FAULT and SAFE
command BRAKE (the drives hold their length: the documented safe state); FAULT → SAFE once the
brake commands have been sent. A cycle whose sensors are invalid (but not yet timed out) repeats the
previous command rather than control on stale data.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import can
import numpy as np

from firmware.attitude import AttitudeFeedback, AttitudeFilter
from firmware.clock import Clock
from firmware.estimator import LegEstimator
from firmware.executive import Executive, Task, validate_schedule
from firmware.leg_controller import LegController
from firmware.modes import Mode, ModeMachine
from firmware.params import FirmwareParams
from firmware.references import Reference
from firmware.telemetry import Telemetry
from firmware.topics import NONDETERMINISTIC, CyclePublisher, schemas
from hal.codec import Protocol
from hal.hal_config import HalConfig
from hal.rx import BodyBusRx, LegBusRx
from hal.timeline import BusTimeline
from hal.tx import MODE_BRAKE, MODE_FORCE, Actuator, SyncSender


@dataclass(frozen=True)
class LegMission:
    """What one leg does: inner controller ("mpc"|"pi"), outer loop ("adaptive"|"constant"|"off"
    |"rigid": braked struts while ACTIVE, the drives holding their length), and its pose
    reference in the leg base frame A."""

    controller: str
    outer: str
    reference: Reference


@dataclass(frozen=True)
class FirmwareConfig:
    """Run configuration of the firmware (the mission), as opposed to its calibrated parameters."""

    period_ns: int
    actuation_delay_ns: int
    missions: tuple[LegMission, ...]
    use_imu: bool
    enable_at_ns: int | None = 0


class Firmware:
    """The whole controller: built once at boot, then driven phase by phase (firmware/executive.py).
    """

    def __init__(
        self,
        params: FirmwareParams,
        protocol: Protocol,
        hal: HalConfig,
        buses: Mapping[str, can.BusABC],
        clock: Clock,
        telemetry: Telemetry,
        config: FirmwareConfig,
        timelines: Mapping[str, BusTimeline] | None = None,
    ) -> None:
        self.p = params
        self.cfg = config
        self.clock = clock
        self.telemetry = telemetry
        n = len(config.missions)
        self.leg_names = tuple(f"leg{i}" for i in range(n))
        expected = (*self.leg_names, *(("body",) if config.use_imu else ()))
        missing = [b for b in expected if b not in buses]
        if missing:
            raise ValueError(f"firmware needs buses {', '.join(missing)}")
        self.buses = buses
        self._timelines = timelines or {}
        self._dt = config.period_ns * 1e-9
        self.sync = SyncSender(protocol)
        self.rx = [LegBusRx(protocol, hal, config.period_ns, name) for name in self.leg_names]
        self.actuators = [Actuator(protocol) for _ in self.leg_names]
        self.body_rx = BodyBusRx(protocol, hal, config.period_ns) if config.use_imu else None
        self.attitude = AttitudeFilter(params.attitude) if config.use_imu else None
        holding = tuple(i for i, m in enumerate(config.missions) if m.outer in ("off", "rigid"))
        self._braked = tuple(m.outer == "rigid" for m in config.missions)
        self.attitude_feedback = (
            AttitudeFeedback(params.attitude, n, holding) if config.use_imu else None)
        geom, plate = params.geometry, params.plate
        self.estimators = [LegEstimator(geom, plate, params.estimator) for _ in range(n)]
        self.controllers = [
            LegController(
                geom,
                plate,
                params.controllers,
                kind=m.controller,
                outer="off" if m.outer == "rigid" else m.outer,  # computed, never sent
                reference=m.reference,
                period_s=self._dt,
                delay_s=config.actuation_delay_ns * 1e-9,
            )
            for m in config.missions
        ]
        if self.attitude_feedback is not None and self.attitude_feedback.heave_free:
            # no pose-holding leg: the light body tilts about its CoM with the plates' lateral
            # forces, so the MPC's X, Y force of the force-tracking legs is scaled down
            # (firmware/leg_controller.py; measured: with the right legs holding, the left legs
            # need none and the full course's force RMS got worse with it, 3.5 -> 4.5 %)
            g = params.controllers.control.free_tilt_xy_gain
            for ctrl in self.controllers:
                if ctrl.force_z:
                    ctrl.xy_gain[:] = g
        self.commands = np.zeros((n, 6))
        self._sensors_ok = np.zeros(n, dtype=bool)
        self._fk_fail = np.zeros(n, dtype=int)
        self._fallback_run = np.zeros(n, dtype=int)
        self._stop_reason: str | None = None
        self.modes = ModeMachine(clock, telemetry)
        for topic, schema in schemas(n, config.use_imu).items():
            telemetry.declare(topic, schema, NONDETERMINISTIC.get(topic.split("/")[-1], ()))
        b = params.executive
        T = config.period_ns
        tasks = [
            Task("sync", "sync", 1, 0, b.ns("sync", T), self._task_sync),
            Task("hal_rx", "compute", 1, 0, b.ns("hal_rx", T), self._task_rx),
            Task("estimate", "compute", 1, 0, b.ns("estimate", T), self._task_estimate),
            Task("supervise", "compute", 1, 0, b.ns("supervise", T), self._task_supervise),
            *(
                Task(f"ctrl{i}", "compute", 1, 0, b.ns("control", T), self._control_task(i))
                for i in range(n)
            ),
            Task("hal_tx", "write", 1, 0, b.ns("hal_tx", T), self._task_tx),
            Task("telemetry", "write", 1, 0, b.ns("telemetry", T), self._task_telemetry),
        ]
        schedule = validate_schedule(tasks, config.period_ns, utilisation=b.utilisation)
        self.executive = Executive(
            schedule, config.period_ns, clock, telemetry, on_fault=self.modes.fault
        )
        self.hal_telemetry_every = params.supervisor.hal_telemetry_every
        self._publisher = CyclePublisher(self)

    # -- driven by the harness or the real-time runner ---------------------------------------
    def run_phase(self, phase: str) -> None:
        self.executive.run_phase(phase)

    def end_tick(self) -> None:
        self.executive.end_tick()

    def request_stop(self, reason: str) -> None:
        """Operator stop (Ctrl-C, SIGTERM): the next write phase commands the safe state."""
        self._stop_reason = reason

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    # -- tasks -------------------------------------------------------------------------------
    def _task_sync(self, tick: int, now: int) -> None:
        for name, bus in self.buses.items():
            self.sync.send(bus, now, self._timelines.get(name))

    def _task_rx(self, tick: int, now: int) -> None:
        for rx, name in zip(self.rx, self.leg_names, strict=True):
            rx.poll(self.buses[name], now)
        if self.body_rx is not None:
            self.body_rx.poll(self.buses["body"], now)
            imu = self.body_rx.imu.read(now)
            if imu.valid:
                # STANDBY: braked struts, drives off, so the gyro reads its bias
                self.attitude.update(imu.gyro_radps, imu.accel_mps2, self._dt,
                                     at_rest=self.modes.mode is Mode.STANDBY)
            if self.modes.mode is Mode.ACTIVE:
                # the legs' plate Z of the last cycle (heave hold; one period late is nothing
                # against its ~1 Hz)
                fb = self.attitude_feedback
                fb.update(self.attitude, self._dt, *(self._plate_z() if fb.heave_free else ()))

    def _task_estimate(self, tick: int, now: int) -> None:
        for i, rx in enumerate(self.rx):
            enc = rx.encoder.read(now)
            frc = rx.force_sensor.read(now)
            ok = bool(enc.valid.all() and frc.valid.all())
            self._sensors_ok[i] = ok
            est = self.estimators[i].update(
                enc.lengths_m, enc.velocities_mps, frc.forces_n, ok, self._dt
            )
            self._fk_fail[i] = 0 if est.valid or not ok else self._fk_fail[i] + 1

    def _task_supervise(self, tick: int, now: int) -> None:
        m = self.modes
        sp = self.p.supervisor
        if self._stop_reason is not None and m.mode not in (Mode.SAFE, Mode.FAULT):
            m.request(Mode.SAFE, self._stop_reason)
            return
        if m.mode is Mode.BOOT:
            m.request(Mode.WAIT_SENSORS, "boot complete")
        elif m.mode is Mode.WAIT_SENSORS:
            missing = self._missing_sensors()
            if not missing and all(e.est.valid for e in self.estimators):
                m.request(Mode.STANDBY, "all sensors valid")
            elif m.time_in_mode_ns() > sp.wait_sensors_timeout_ns:
                m.fault("sensors not heard: " + (", ".join(missing) or "forward kinematics"))
        elif m.mode is Mode.STANDBY:
            if self.cfg.enable_at_ns is not None and now >= self.cfg.enable_at_ns:
                self._activate()
                m.request(Mode.ACTIVE, "mission enabled")
        elif m.mode is Mode.ACTIVE:
            timed_out = self._timed_out_nodes()
            if timed_out:
                m.fault("node timeout: " + ", ".join(timed_out))
            elif (self._fk_fail >= sp.fk_fault_cycles).any():
                m.fault(f"forward kinematics failed {sp.fk_fault_cycles} cycles on leg "
                        f"{int(np.argmax(self._fk_fail >= sp.fk_fault_cycles))}")
            elif (self._fallback_run >= sp.fallback_fault_cycles).any():
                m.fault(f"MPC fallback {sp.fallback_fault_cycles} cycles in a row")
        elif m.mode is Mode.FAULT:
            m.request(Mode.SAFE, "safe state commanded")

    def _control_task(self, i: int):
        ctrl = self.controllers[i]
        est = self.estimators[i]

        def run(tick: int, now: int) -> None:
            if self.modes.mode is not Mode.ACTIVE:
                return
            if not (self._sensors_ok[i] and est.est.valid):
                return  # repeat the previous command this cycle
            if ctrl.impedance is not None and self.attitude is not None:
                ctrl.f_correction = float(self.attitude_feedback.corrections[i])
            if self.attitude_feedback is not None:
                ctrl.f_xy[:] = self.attitude_feedback.yaw_forces[i]
            self.commands[i] = ctrl.step(est.est, now, self.executive.tick_start_ns(tick))
            res = ctrl.last_result
            if res is not None and res.fallback:
                self._fallback_run[i] += 1
            else:
                self._fallback_run[i] = 0

        return run

    def _task_tx(self, tick: int, now: int) -> None:
        mode = MODE_FORCE if self.modes.mode is Mode.ACTIVE else MODE_BRAKE
        for i, name in enumerate(self.leg_names):
            leg_mode = MODE_BRAKE if self._braked[i] else mode
            forces = self.commands[i] if leg_mode == MODE_FORCE else self._zero6
            self.actuators[i].write(self.buses[name], forces, leg_mode, now,
                                    self._timelines.get(name))

    _zero6 = np.zeros(6)

    def _task_telemetry(self, tick: int, now: int) -> None:
        self._publisher.publish(tick, now)

    # -- helpers -----------------------------------------------------------------------------
    def _activate(self) -> None:
        for ctrl, est in zip(self.controllers, self.estimators, strict=True):
            ctrl.activate(est.est, f_target=est.est.support_force)
        if self.attitude_feedback is not None:
            self.attitude_feedback.reset(self.attitude, self._plate_z()[0])
        self._fallback_run[:] = 0

    def _plate_z(self) -> tuple[np.ndarray, np.ndarray]:
        """Each leg's estimated plate Z (m) and Z rate (m/s) in A."""
        return (np.array([e.est.pose[2] for e in self.estimators]),
                np.array([e.est.twist[2] for e in self.estimators]))

    def _missing_sensors(self) -> list[str]:
        out = []
        for name, rx in zip(self.leg_names, self.rx, strict=True):
            out += [f"{name} node {nid}" for nid, h in rx.health.items() if not _heard(h)]
        if self.body_rx is not None and not self.body_rx.imu.reading.valid:
            out.append("body IMU")
        return out

    def _timed_out_nodes(self) -> list[str]:
        out = []
        for name, rx in zip(self.leg_names, self.rx, strict=True):
            out += [f"{name} node {nid}" for nid, h in rx.health.items() if h.timed_out]
        if self.body_rx is not None:
            out += [f"body node {nid}" for nid, h in self.body_rx.health.items() if h.timed_out]
        return out


def _heard(h) -> bool:
    return not h.timed_out and h.frames_ok > 0
