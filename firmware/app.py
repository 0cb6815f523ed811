"""The firmware application: HAL drivers, estimators, controllers and the mode logic, one schedule.

`Firmware` is what runs on the robot's controller board and, unchanged, in the lockstep
simulation: it is given python-can buses (one per leg, `leg0..leg{n-1}`, and `body` for the IMU),
a clock and a telemetry sink, and never anything from the plant.

The static schedule (all tasks every tick, in table order within a phase):

| phase   | task        | what it does                                                        |
|---------|-------------|---------------------------------------------------------------------|
| sync    | `sync`      | SYNC on every bus                                                   |
| compute | `hal_rx`    | drain every bus, decode, check E2E/freshness, count (hal/rx.py)     |
| compute | `attitude`  | IMU filter and body-level feedback (firmware/attitude.py; IMU only) |
| compute | `estimate`  | per leg: FK, twist, external wrench (firmware/estimator.py)         |
| compute | `supervise` | the mode logic below                                                |
| compute | `ctrl<i>`   | per leg: outer impedance + MPC/PI (firmware/leg_controller.py)      |
|         |             | (force-tracking legs: target + IMU attitude correction, attitude.py) |
| write   | `hal_tx`    | per leg: six force commands, FORCE in ACTIVE, BRAKE otherwise       |
| write   | `safe_stop` | operator stop: once BRAKE went out on every leg, enter SAFE         |
| write   | `telemetry` | estimates, commands, MPC status, IMU attitude, HAL counters         |

Mode logic (`supervise`; every rule, threshold and reason: docs/faults.md "The supervisor"):
BOOT → WAIT_SENSORS at the first tick; WAIT_SENSORS → STANDBY once every expected sensor is valid,
every leg's FK converges and every bus and node is healthy (hal/rx.py: heard, NMT operational,
heartbeat alive, no EMCY, not bus-off; → FAULT naming what is missing after
`modes.wait_sensors_timeout_s`); in STANDBY a HAL fault → FAULT (a node lost there never gets a
FORCE command); STANDBY → ACTIVE at the mission's enable time (controllers start bumplessly from
the measured strut forces; force-tracking legs take their current support force as target, as the
paper did); in ACTIVE a HAL fault, a plausibility rule (firmware/supervisor.py `SensorChecks`:
stuck encoder, length/velocity disagreement, frozen load cell, force not following its command),
`supervisor.fk_fault_cycles` failed FK solves in a row, `supervisor.fallback_fault_cycles` MPC
fallbacks in a row, or a whole-robot FAULT rule (`RobotChecks`: tilt, support loss) → FAULT; a
whole-robot degrade rule (sustained saturation, oscillation) → STANDBY with braked struts,
latched. FAULT and SAFE command BRAKE (the drives hold their length: the documented safe state);
FAULT → SAFE once the brake commands have been sent. A cycle whose sensors are invalid (not yet
timed out) or flagged by a plausibility rule repeats the previous command rather than control on
them; `invalid_readings_used` counts any control step that did (must stay 0).

The runtime interface (what a lockstep harness or a real-time runner may use; nothing else):
`run_phase`, `end_tick`, `mode`, `on_transition`, `request_safe_stop`, `safe_state_reached`,
`expected_nodes`, `executive_stats` and `skip_ticks` (and, for tests, `invalid_readings_used`).
An operator stop (`request_safe_stop`) makes the next write phase command BRAKE on every leg
(`hal_tx`), after which `safe_stop` enters SAFE in the same phase.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import can
import numpy as np

from firmware.attitude import AttitudeFeedback, AttitudeFilter
from firmware.clock import Clock
from firmware.estimator import EstimatorBank, LegEstimator
from firmware.executive import TOPIC as EXECUTIVE_TOPIC
from firmware.executive import Executive, ExecutiveStats, Task, validate_schedule
from firmware.kernels.warmup import warm_up
from firmware.leg_controller import LegController, LegInputs
from firmware.load_transfer import LoadTransfer
from firmware.modes import TOPIC as MODE_TOPIC
from firmware.modes import Mode, ModeMachine, Transition
from firmware.params import FirmwareParams
from firmware.references import Reference
from firmware.supervisor import DEGRADE, FAULT, RobotChecks, SensorChecks
from firmware.telemetry import Telemetry
from firmware.topics import Channel, CyclePublisher, HalCounters, channel_schemas
from hal.codec import Protocol
from hal.hal_config import HalConfig
from hal.rx import BodyBusRx, LegBusRx, LegReadings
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
        warm_up()  # the kernels' first (slow) calls happen at boot, not in a task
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
        # every leg's readings in one stacked buffer: the estimates run in one kernel call
        self._readings = np.zeros((n, 3, len(protocol.cylinders)))
        self.rx = [LegBusRx(protocol, hal, config.period_ns, name, readings=self._readings[i])
                   for i, name in enumerate(self.leg_names)]
        self._sensors_ok = np.zeros(n, dtype=bool)
        self._leg_readings = LegReadings(self.rx, self._readings, self._sensors_ok)
        self.actuators = [Actuator(protocol) for _ in self.leg_names]
        # the write task's per-leg (actuator, bus, timeline), bound once (it runs every cycle)
        self._tx_legs = tuple((self.actuators[i], buses[name], self._timelines.get(name))
                              for i, name in enumerate(self.leg_names))
        self.body_rx = BodyBusRx(protocol, hal, config.period_ns) if config.use_imu else None
        self.attitude = AttitudeFilter(params.attitude) if config.use_imu else None
        holding = tuple(i for i, m in enumerate(config.missions) if m.outer in ("off", "rigid"))
        self._braked = tuple(m.outer == "rigid" for m in config.missions)
        self.attitude_feedback = (
            AttitudeFeedback(params.attitude, n, holding) if config.use_imu else None)
        geom, plate = params.geometry, params.plate
        mp = params.controllers.mpc
        fb = self.attitude_feedback
        self.load_transfer = (
            LoadTransfer(params.controllers.control.load_transfer, mp.body_mass_kg,
                         mp.body_base_z_m, geom.neutral_height_m, plate.mass_kg, n,
                         pitch_free=fb.pitch_free, roll_free=fb.roll_free)
            if fb is not None else None)
        self.estimators = [LegEstimator(geom, plate, params.estimator) for _ in range(n)]
        self._estimate_all = EstimatorBank(self.estimators, self._readings).update
        # no pose-holding leg: the light body tilts about its CoM with the plates' lateral
        # forces, so the MPC's X, Y force of the force-tracking legs is scaled down
        # (firmware/leg_controller.py; the rig has no IMU)
        heave_free = self.attitude_feedback is not None and self.attitude_feedback.heave_free
        xy_gain = params.controllers.control.free_tilt_xy_gain if heave_free else 1.0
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
                xy_gain=xy_gain,
                free_base=config.use_imu,
            )
            for m in config.missions
        ]
        self._inputs = [LegInputs() for _ in range(n)]
        self._plate_z_now = np.zeros(n)
        self._plate_zdot_now = np.zeros(n)
        self.commands = np.zeros((n, 6))
        self._unflagged = np.zeros(n, dtype=bool)  # legs no plausibility rule flags
        self._fk_fail = np.zeros(n, dtype=int)
        self._fallback_run = np.zeros(n, dtype=int)
        self._brake_sent = np.zeros(n, dtype=bool)
        self._stop_reason: str | None = None
        sv = params.supervision
        tpdo = protocol.node_message(protocol.cylinders[0], "TPDO").spec
        braked = tuple(i for i, b in enumerate(self._braked) if b)
        self.sensor_checks = SensorChecks(
            sv, n, self._dt, tpdo.signal("strut_length").scale,
            tpdo.signal("strut_force").scale, params.controllers.control.actuator_lag_s, braked)
        tracking = tuple(i for i, m in enumerate(config.missions) if m.outer != "off")
        self.robot_checks = (RobotChecks(sv, n, self._dt, params.controllers.mpc.u_max_n,
                                         support_legs=tracking, braked_legs=braked)
                             if config.use_imu else None)
        # what the sensor checks load per leg: the readings and both sensors' flags
        self._loads = tuple((rx.encoder.reading.lengths_m, rx.encoder.reading.velocities_mps,
                             rx.force_sensor.reading.forces_n, both)
                            for rx, both in zip(self.rx, self._leg_readings.both_rows,
                                                strict=True))
        self._support = np.zeros(n)
        self._degraded = ""  # why the struts were braked from ACTIVE (latched: no re-enable)
        self._used_invalid = 0
        self.modes = ModeMachine(clock, telemetry)
        for topic, (schema, nondet) in channel_schemas(n, config.use_imu).items():
            if topic not in (MODE_TOPIC, EXECUTIVE_TOPIC):  # they declare their own
                telemetry.declare(topic, schema, nondet)
        b = params.executive
        T = config.period_ns
        tasks = [
            Task("sync", "sync", 1, 0, b.ns("sync", T), self._task_sync),
            Task("hal_rx", "compute", 1, 0, b.ns("hal_rx", T), self._task_rx),
            *((Task("attitude", "compute", 1, 0, b.ns("attitude", T), self._task_attitude),)
              if config.use_imu else ()),
            Task("estimate", "compute", 1, 0, b.ns("estimate", T), self._task_estimate),
            Task("supervise", "compute", 1, 0, b.ns("supervise", T), self._task_supervise),
            *(
                Task(f"ctrl{i}", "compute", 1, 0, b.ns("control", T), self._control_task(i))
                for i in range(n)
            ),
            Task("hal_tx", "write", 1, 0, b.ns("hal_tx", T), self._task_tx),
            Task("safe_stop", "write", 1, 0, b.ns("safe_stop", T), self._task_safe_stop),
            Task("telemetry", "write", 1, 0, b.ns("telemetry", T), self._task_telemetry),
        ]
        schedule = validate_schedule(tasks, config.period_ns, utilisation=b.utilisation)
        self.executive = Executive(
            schedule, config.period_ns, clock, telemetry, on_fault=self.modes.fault
        )
        self._publisher = CyclePublisher(telemetry, self._channels(params))
        self._receivers = (*self.rx, *((self.body_rx,) if self.body_rx is not None else ()))
        self._health = tuple(h for rx in self._receivers for h in rx.health.values())

    def _channels(self, params: FirmwareParams) -> list[Channel]:
        """What the telemetry task publishes; each component fills its own message."""
        out: list[Channel] = []
        for i, (est, ctrl) in enumerate(zip(self.estimators, self.controllers, strict=True)):
            out.append(Channel(f"/fw/leg{i}/estimate", {}, est.fill_msg))
            out.append(Channel(f"/fw/leg{i}/control", {},
                               _control_filler(ctrl, self.commands[i], est)))
        if self.body_rx is not None:
            out.append(Channel("/fw/imu", {}, self._fill_imu))
        receivers = [*zip(self.leg_names, self.rx, strict=True),
                     *((("body", self.body_rx),) if self.body_rx is not None else ())]
        out.append(Channel("/fw/hal", {}, HalCounters(receivers).fill,
                           params.supervisor.hal_telemetry_every))
        return out

    # -- the runtime interface (module docstring) -----------------------------------------------
    def run_phase(self, phase: str) -> None:
        """Run one phase of the current tick: "sync" | "compute" | "write" (in that order)."""
        self.executive.run_phase(phase)

    def end_tick(self) -> None:
        """Close the current tick (accounting, executive telemetry)."""
        self.executive.end_tick()

    @property
    def mode(self) -> Mode:
        """The current mode (compare with `is`)."""
        return self.modes.mode

    def on_transition(self, cb: Callable[[Transition], object]) -> None:
        """Call `cb(Transition)` at every mode change, in the phase it happens."""
        self.modes.on_transition(cb)

    def request_safe_stop(self, reason: str) -> None:
        """Operator stop (Ctrl-C, SIGTERM): the next write phase commands BRAKE on every leg,
        then the firmware enters SAFE (its `safe_stop` task)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def request_stop(self, reason: str) -> None:
        """Former name of `request_safe_stop` (kept for existing callers)."""
        self.request_safe_stop(reason)

    @property
    def safe_state_reached(self) -> bool:
        """The mode is SAFE and BRAKE has been sent on every leg."""
        return self.modes.mode is Mode.SAFE and bool(self._brake_sent.all())

    @property
    def expected_nodes(self) -> Mapping[str, tuple[int, ...]]:
        """Bus name -> the node ids the firmware listens to on it."""
        out = {name: tuple(rx.health) for name, rx in zip(self.leg_names, self.rx, strict=True)}
        if self.body_rx is not None:
            out["body"] = tuple(self.body_rx.health)
        return out

    def executive_stats(self) -> ExecutiveStats:
        """Per-task count/mean/p99/max/overruns and the cycle's figures (a snapshot)."""
        return self.executive.snapshot()

    @property
    def invalid_readings_used(self) -> int:
        """Control steps run on a reading that was invalid or flagged by a rule, plus readings
        the HAL handed out as valid that its own re-check finds invalid: must stay 0."""
        return self._used_invalid + sum(rx.served_invalid for rx in self._receivers)

    def skip_ticks(self, n: int) -> None:
        """The runtime skipped `n` deadlines (its overrun policy): the tick grid moves on."""
        self.executive.skip(n)

    # -- tasks -------------------------------------------------------------------------------
    def _task_sync(self, tick: int, now: int) -> None:
        for name, bus in self.buses.items():
            self.sync.send(bus, now, self._timelines.get(name))

    def _task_rx(self, tick: int, now: int) -> None:
        for rx, name in zip(self.rx, self.leg_names, strict=True):
            rx.poll(self.buses[name], now)
        if self.body_rx is not None:
            self.body_rx.poll(self.buses["body"], now)

    def _task_attitude(self, tick: int, now: int) -> None:
        imu = self.body_rx.imu.read(now)
        if imu.valid:
            # STANDBY: braked struts, drives off, so the gyro reads its bias
            self.attitude.update(imu.gyro_radps, imu.accel_mps2, self._dt,
                                 at_rest=self.modes.mode is Mode.STANDBY and not self._degraded)
            self.load_transfer.update(imu.accel_mps2, self._dt)
        if self.modes.mode is Mode.ACTIVE:
            # the legs' plate Z and support forces of the last cycle (heave hold, unloaded
            # wheels; one period late is nothing against their ~1 Hz)
            fb = self.attitude_feedback
            z, zd = self._plate_z() if fb.heave_free else (None, None)
            fb.update(self.attitude, self._dt, z, zd, self._support_forces())

    def _task_estimate(self, tick: int, now: int) -> None:
        checks = self.sensor_checks
        ok_all, commands = self._sensors_ok, self.commands
        self._leg_readings.read(now)  # every leg's readings and flags in one call: ok_all
        for i, (lengths, velocities, forces, valid) in enumerate(self._loads):
            checks.load(i, lengths, velocities, forces, valid, commands[i])
        checks.update()  # plausibility rules (firmware/supervisor.py); the supervisor acts
        np.logical_and(ok_all, np.logical_not(checks.leg_suspect, out=self._unflagged),
                       out=ok_all)
        self._estimate_all(ok_all, self._dt)  # every leg in one kernel call
        fk_fail = self._fk_fail
        for i, estimator in enumerate(self.estimators):
            fk_fail[i] = 0 if estimator.est.valid or not ok_all[i] else fk_fail[i] + 1

    def _task_supervise(self, tick: int, now: int) -> None:
        m = self.modes
        sp = self.p.supervisor
        if self._stop_reason is not None and not m.mode.is_terminal:
            return  # the operator stop is the write phase's (`_task_safe_stop`)
        rule = self.sensor_checks.fault
        if m.mode is Mode.BOOT:
            m.request(Mode.WAIT_SENSORS, "boot complete")
        elif m.mode is Mode.WAIT_SENSORS:
            missing = self._missing_sensors()
            if rule:
                m.fault(rule)
            elif not missing and all(e.est.valid for e in self.estimators) and self._healthy():
                m.request(Mode.STANDBY, "all sensors valid")
            elif m.time_in_mode_ns() > sp.wait_sensors_timeout_ns:
                m.fault("sensors not heard: " + (", ".join(missing) or self._hal_fault()
                                                 or "forward kinematics"))
        elif m.mode is Mode.STANDBY:
            # braked struts with a node lost, a drive stopped or in EMCY: never ACTIVE
            hal = self._hal_fault()
            if hal or rule:
                m.fault(hal or rule)
            elif (self.cfg.enable_at_ns is not None and now >= self.cfg.enable_at_ns
                  and not self._degraded):
                self._activate()
                m.request(Mode.ACTIVE, "mission enabled")
        elif m.mode is Mode.ACTIVE:
            hal = self._hal_fault()
            if hal or rule:
                m.fault(hal or rule)
            # builtin max over a list: a numpy reduction costs ~5x as much on 4 counters
            elif max(self._fk_fail.tolist()) >= sp.fk_fault_cycles:
                m.fault(f"forward kinematics failed {sp.fk_fault_cycles} cycles on leg "
                        f"{int(np.argmax(self._fk_fail >= sp.fk_fault_cycles))}")
            elif max(self._fallback_run.tolist()) >= sp.fallback_fault_cycles:
                m.fault(f"MPC fallback {sp.fallback_fault_cycles} cycles in a row")
            elif self.robot_checks is not None:
                self._robot_rules()
        elif m.mode is Mode.FAULT:
            m.request(Mode.SAFE, "safe state commanded")

    def _control_task(self, i: int):
        # everything the task looks up, bound once at boot (the task runs every cycle)
        ctrl = self.controllers[i]
        est = self.estimators[i]
        inputs = self._inputs[i]
        checks, rx = self.sensor_checks, self.rx[i]
        # the readings' flag arrays are preallocated by the HAL and updated in place
        enc_valid, frc_valid = rx.encoder.reading.valid, rx.force_sensor.reading.valid
        modes, active = self.modes, Mode.ACTIVE
        others = tuple(c for c in self.controllers if c is not ctrl)
        sensors_ok, suspect, fallback_run = self._sensors_ok, checks.leg_suspect, self._fallback_run
        fb, lt = self.attitude_feedback, self.load_transfer
        tracking = fb is not None and ctrl.impedance is not None
        command = self.commands[i]
        step = ctrl.step

        def run(tick: int, now: int) -> None:
            if modes.mode is not active or self._stop_reason is not None:
                return
            e = est.est
            if not (sensors_ok[i] and e.valid):
                return  # repeat the previous command this cycle
            # builtin all over a list: ndarray.all costs ~8x as much on six flags
            if (suspect[i] or not all(enc_valid.tolist())
                    or not all(frc_valid.tolist())):
                self._used_invalid += 1  # an independent re-check: must never count
            sat = False
            for c in others:
                if c.saturated:
                    sat = True
                    break
            inputs.others_saturated = sat
            if fb is not None:
                if tracking:
                    inputs.f_correction = float(fb.corrections[i])
                    ctrl.f_target = lt.target(i)
                elif fb.levels:
                    # a pose-holding leg: the levelling offset of its Z reference
                    ctrl.z_offset = float(fb.z_level[i])
                inputs.f_xy[:] = fb.yaw_forces[i]
            command[:] = step(e, now, self.executive.tick_start_ns(tick), inputs)
            res = ctrl.last_result
            if res is not None and res.fallback:
                fallback_run[i] += 1
            else:
                fallback_run[i] = 0

        return run

    def _task_tx(self, tick: int, now: int) -> None:
        force = self.modes.mode is Mode.ACTIVE and self._stop_reason is None
        mode = MODE_FORCE if force else MODE_BRAKE
        if not force:
            self.sensor_checks.stop_forcing()  # a braked strut is not judged against a command
        braked, commands, brake_sent = self._braked, self.commands, self._brake_sent
        for i, (actuator, bus, timeline) in enumerate(self._tx_legs):
            leg_mode = MODE_BRAKE if braked[i] else mode
            forces = commands[i] if leg_mode == MODE_FORCE else self._zero6
            brake_sent[i] = False
            actuator.write(bus, forces, leg_mode, now, timeline)
            brake_sent[i] = leg_mode == MODE_BRAKE

    _zero6 = np.zeros(6)

    def _task_safe_stop(self, tick: int, now: int) -> None:
        m = self.modes
        if (self._stop_reason is not None and not m.mode.is_terminal
                and self._brake_sent.all()):
            m.request(Mode.SAFE, self._stop_reason)

    def _task_telemetry(self, tick: int, now: int) -> None:
        self._publisher.publish(tick, now)

    def _fill_imu(self, msg: dict) -> None:
        r = self.body_rx.imu.reading
        msg["gyro"] = r.gyro_radps.tolist()
        msg["accel"] = r.accel_mps2.tolist()
        msg["roll"] = self.attitude.roll
        msg["pitch"] = self.attitude.pitch
        msg["valid"] = bool(r.valid)

    # -- helpers -----------------------------------------------------------------------------
    def _activate(self) -> None:
        for ctrl, est in zip(self.controllers, self.estimators, strict=True):
            ctrl.activate(est.est, f_target=est.est.support_force)
        self.sensor_checks.activate()
        if self.robot_checks is not None:
            self.robot_checks.reset()
        if self.attitude_feedback is not None:
            self.attitude_feedback.reset(self.attitude, self._plate_z()[0],
                                         self._support_forces())
            self.load_transfer.reset(np.array([c.f_target for c in self.controllers]))
        self._fallback_run[:] = 0

    def _support_forces(self) -> np.ndarray:
        """Each leg's estimated support force (N, reused buffer)."""
        for i, e in enumerate(self.estimators):
            self._support[i] = e.est.support_force
        return self._support

    def _plate_z(self) -> tuple[np.ndarray, np.ndarray]:
        """Each leg's estimated plate Z (m) and Z rate (m/s) in A (reused buffers)."""
        z, zd = self._plate_z_now, self._plate_zdot_now
        for i, e in enumerate(self.estimators):
            z[i] = e.est.pose[2]
            zd[i] = e.est.twist[2]
        return z, zd

    def _missing_sensors(self) -> list[str]:
        out = []
        for name, rx in zip(self.leg_names, self.rx, strict=True):
            out += [f"{name} node {nid}" for nid, h in rx.health.items() if not _heard(h)]
        if self.body_rx is not None and not self.body_rx.imu.reading.valid:
            out.append("body IMU")
        return out

    def _robot_rules(self) -> None:
        """Whole-robot rules (firmware/supervisor.py `RobotChecks`): FAULT, or degrade to
        braked struts (ACTIVE -> STANDBY, latched) with the reason on /fw/mode."""
        rc = self.robot_checks
        g = self.body_rx.imu.reading.gyro_radps
        verdict = rc.update(self.attitude.roll, self.attitude.pitch, float(g[0]), float(g[1]),
                            self._support_forces(), self.commands)
        if verdict == FAULT:
            self.modes.fault(rc.reason)
        elif verdict == DEGRADE:
            self._degraded = rc.reason
            self.sensor_checks.stop_forcing()
            self.modes.request(Mode.STANDBY, rc.reason)

    def _healthy(self) -> bool:
        return all(rx.healthy for rx in self._receivers)

    def _hal_fault(self) -> str:
        """"" when every bus and node is healthy (hal/rx.py), else the FAULT reason: the timed-out
        nodes, else every problem the HAL reports (bus-off, NMT state, EMCY, heartbeat lost)."""
        if self._healthy():
            return ""  # the every-cycle case: no string built
        timed_out = self._timed_out_nodes()
        if timed_out:
            return "node timeout: " + ", ".join(timed_out)
        return "; ".join(f for rx in self._receivers for f in rx.faults())

    def _timed_out_nodes(self) -> list[str]:
        if not any(h.timed_out for h in self._health):
            return []  # the every-cycle case: no list of names built
        out = []
        for name, rx in zip(self.leg_names, self.rx, strict=True):
            out += [f"{name} node {nid}" for nid, h in rx.health.items() if h.timed_out]
        if self.body_rx is not None:
            out += [f"body node {nid}" for nid, h in self.body_rx.health.items() if h.timed_out]
        return out


def _control_filler(ctrl: LegController, command: np.ndarray, est: LegEstimator):
    def fill(msg: dict) -> None:
        ctrl.fill_msg(msg, command, est.est)

    return fill


def _heard(h) -> bool:
    return not h.timed_out and h.frames_ok > 0
