"""A synthetic but realistic whole-robot message stream, for the log tools' tests and benchmarks.

One cycle k (t_k = k·period_ns) carries what the lockstep harness will log (docs/topics.md):
53 frames (per leg bus: SYNC tx, six strut-sensor frames rx, six command frames tx; one IMU
frame on ``body``), the four legs' ``estimate`` and ``control``, ``/fw/imu``, ``/fw/executive``,
``/plant/truth``, ``/fw/hal`` every 100 cycles and ``/fw/mode`` on transitions.

Every message has its producer's shape (`tools.logtools.channels`): the realistic values below
are poured into the schema (`conform`), and fields the generator does not know are sampled from
the schema, so a producer's schema change cannot leave the synthetic stream behind.

Values are smooth functions of time plus seeded noise, stored as numpy arrays as producers hold
them. Fields the contract marks nondeterministic come from a *separate* generator
(``noise_seed``), so two runs with the same ``seed`` and different ``noise_seed`` differ only in
those fields — what `wheelleg log compare` must call identical.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tools.logtools.channels import sim_channels

LEGS = 4
SYNC_ID = 0x080
SENSOR_BASE = 0x181  # + strut index, per leg bus
COMMAND_BASE = 0x201
IMU_ID = 0x301
Frame = tuple[str, int, int, bytes, str]  # bus, t_ns, id, data, direction


def schemas(legs: int = LEGS) -> dict[str, tuple[dict, tuple[str, ...]]]:
    """Topic -> (schema, nondeterministic fields) of everything but ``/can/*``."""
    return {
        t: (c.schema, c.nondeterministic)
        for t, c in sim_channels(legs, True).items()
        if not t.startswith("/can/")
    }


def conform(schema: dict, values: Any, rng: np.random.Generator) -> Any:
    """`values` shaped by `schema`: known fields kept, missing ones sampled, unknown dropped."""
    t = schema.get("type")
    if t == "object":
        have = values if isinstance(values, dict) else {}
        props = schema.get("properties", {})
        return {k: conform(sub, have.get(k), rng) for k, sub in props.items()}
    if values is not None and t != "array":
        return values
    if t == "array":
        if values is not None and (schema["items"].get("type") != "object"):
            return values
        n = schema.get("minItems", 2)
        items = list(values) if values is not None else [None] * n
        return [conform(schema["items"], v, rng) for v in items]
    if t == "string":
        return schema["enum"][0] if "enum" in schema else "none"
    if t == "integer":
        return int(rng.integers(0, 100))
    if t == "boolean":
        return True
    return float(rng.normal())


@dataclass
class SyntheticRobot:
    """Generates cycle k's frames and messages; deterministic in (`seed`, `noise_seed`)."""

    seed: int = 0
    noise_seed: int = 0
    period_ns: int = 3_000_000
    legs: int = LEGS
    _rng: np.random.Generator = field(init=False, repr=False)
    _noise: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.random.default_rng([self.noise_seed, 1])
        self._mode = "BOOT"
        self._schemas = {t: sc for t, (sc, _) in schemas(self.legs).items()}

    def frames(self, k: int) -> list[Frame]:
        t = k * self.period_ns
        out: list[Frame] = []
        bit_ns = 110_000  # one 8-byte frame at 1 Mbit/s, stuffing included
        for i in range(self.legs):
            bus = f"leg{i}"
            out.append((bus, t, SYNC_ID, b"", "tx"))
            payload = self._rng.integers(0, 256, size=(12, 8), dtype=np.uint8)
            for j in range(6):
                out.append((bus, t + (1 + j) * bit_ns, SENSOR_BASE + j, payload[j].tobytes(), "rx"))
            for j in range(6):
                tc = t + (8 + j) * bit_ns
                out.append((bus, tc, COMMAND_BASE + j, payload[6 + j].tobytes(), "tx"))
        imu = self._rng.integers(0, 256, 8, np.uint8).tobytes()
        out.append(("body", t + bit_ns, IMU_ID, imu, "rx"))
        return out

    def messages(self, k: int) -> list[tuple[str, int, dict[str, Any]]]:
        t = k * self.period_ns
        s = t * 1e-9
        out: list[tuple[int, str, dict[str, Any]]] = []
        mode = "BOOT" if k == 0 else "STANDBY" if k < 20 else "ACTIVE"
        if mode != self._mode or k == 0:
            msg = {"mode": mode, "previous": self._mode, "reason": "synthetic"}
            out.append((t, "/fw/mode", msg))
            self._mode = mode
        z = -0.976 + 0.02 * np.sin(2 * np.pi * 1.5 * s)
        plate = np.zeros((self.legs, 6))
        for i in range(self.legs):
            out += self._leg(t, i, z, plate)
        out += self._body(t, k)
        out.append((t, "/plant/truth", self._truth(s, z, plate)))
        r = self._rng
        return [(topic, tt, conform(self._schemas[topic], msg, r)) for tt, topic, msg in out]

    def _leg(self, t: int, i: int, z: float, plate: np.ndarray) -> list[tuple[int, str, dict]]:
        """Leg i's estimate and control (its plate pose goes into `plate[i]`)."""
        r, s = self._rng, t * 1e-9
        pose = np.array([0.0, 0.0, z, 0.0, 0.0, 0.0]) + r.normal(0, 1e-4, 6)
        plate[i] = pose
        lengths = 1.05 + r.normal(0, 1e-3, 6)
        forces = 250.0 + 40 * np.sin(2 * np.pi * s + i) + r.normal(0, 2, 6)
        support = float(forces.sum() * 0.8)
        estimate = {
            "pose": pose, "twist": r.normal(0, 1e-3, 6), "strut_lengths": lengths,
            "strut_forces": forces, "support_force": support,
            "fk_iterations": int(r.integers(1, 4)), "fk_status": "converged", "valid": True,
        }
        control = {
            "controller": "mpc", "ref": np.array([0, 0, -0.976, 0, 0, 0.0]),
            "command": forces + r.normal(0, 1, 6), "mpc_status": "solved",
            "mpc_iterations": int(r.integers(3, 9)),
            "mpc_solve_time_s": float(self._noise.uniform(3e-5, 9e-5)),
            "mpc_cost": float(r.uniform(0, 1)), "mpc_slack": 0.0, "fallback": False,
            "z_offset": float(z + 0.976), "f_target": 1200.0, "f_meas": support,
            "imp_e": float(r.normal(0, 1e-3)), "imp_e_dot": float(r.normal(0, 1e-2)),
            "imp_w": float(r.uniform(0.5, 1.5)),
        }
        return [(t, f"/fw/leg{i}/estimate", estimate), (t, f"/fw/leg{i}/control", control)]

    def _body(self, t: int, k: int) -> list[tuple[int, str, dict]]:
        """The IMU, the executive's timing and (every 100 cycles) the HAL counters."""
        r = self._rng
        out: list[tuple[int, str, dict]] = [(t, "/fw/imu", {
            "gyro": r.normal(0, 1e-3, 3), "accel": np.array([0, 0, 9.81]) + r.normal(0, 1e-2, 3),
            "roll": float(r.normal(0, 1e-3)), "pitch": float(r.normal(0, 1e-3)), "valid": True,
        })]
        tasks = ("hal_rx", "estimate", "control", "hal_tx")
        exec_ns = self._noise.integers(5_000, 90_000, len(tasks))
        out.append((t, "/fw/executive", {
            "tick": k, "exec_ns": dict(zip(tasks, exec_ns.tolist(), strict=True)),
            "overruns": dict.fromkeys(tasks, 0),
        }))
        if k % 100 == 0:
            counters = dict.fromkeys(("timeout", "repeat", "skip", "crc", "length", "range",
                                      "unknown"), 0)
            out.append((t, "/fw/hal", {
                f"leg{i}": {f"strut{j}": dict(counters) for j in range(6)} for i in range(self.legs)
            }))
        return out

    def _truth(self, s: float, z: float, plate: np.ndarray) -> dict[str, Any]:
        r = self._rng
        return {
            "body_pose": np.array([0.5 * s, 0, 1.2 + (z + 0.976), 0, 0, 0]),
            "body_twist": np.array([0.5, 0, 0, 0, 0, 0.0]) + r.normal(0, 1e-3, 6),
            "body_accel_z": float(r.normal(0, 0.1)),
            "legs": [{
                "plate_pose": plate[i], "strut_lengths": 1.05 + r.normal(0, 1e-3, 6),
                "strut_forces": 250 + r.normal(0, 2, 6), "drive_modes": np.ones(6),
                "plate_twist": r.normal(0, 1e-3, 6),
            } for i in range(self.legs)],
            "support_n": 1200 + r.normal(0, 5, self.legs),
            "contact_normal_n": 1200 + r.normal(0, 5, self.legs),
            "contact_tangential_n": r.normal(0, 5, self.legs),
            "wheel_x_m": 0.5 * s + np.array([0.4, -0.4, 0.4, -0.4])[: self.legs],
            "distance_m": 0.5 * s,
        }

    def cycles(self, n: int) -> Iterator[tuple[list[Frame], list[tuple[str, int, dict]]]]:
        for k in range(n):
            yield self.frames(k), self.messages(k)


def record_cycles(rec: Any, robot: SyntheticRobot, n: int, start: int = 0) -> int:
    """Write cycles start..start+n-1 to a `Recorder` (declaring topics first); return messages."""
    for topic, (schema, nondet) in schemas(robot.legs).items():
        rec.declare(topic, schema, nondet)
    count = 0
    for k in range(start, start + n):
        frames = robot.frames(k)
        for bus, t, cid, data, d in frames:
            rec.frame(bus, t, cid, data, d)
        msgs = robot.messages(k)
        for topic, t, msg in msgs:
            rec.publish(topic, t, msg)
        count += len(frames) + len(msgs)
    return count
