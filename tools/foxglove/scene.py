"""The robot in Foxglove's 3D panel: frame transforms, a scene of the robot, log records.

Channels (Foxglove's well-known schemas, protobuf-encoded by the foxglove SDK, as the SDK's own
MCAP writer does):

- ``/tf/truth``: world -> ``body`` -> ``leg<i>`` (leg base A) -> ``leg<i>/plate`` (B) ->
  ``leg<i>/wheel``, from the plant's ground truth;
- ``/tf/estimate``: ``body`` -> ``est/leg<i>`` -> ``est/leg<i>/plate`` -> ``est/leg<i>/wheel``,
  the firmware's own plate estimate (it has no body pose: hung from the true body);
- ``/scene/robot``: body box, the 24 struts coloured by transmitted force (blue pulls, red pushes,
  full colour at the actuator force limit, ``[scene] force_colours`` steps), plates and wheels;
- ``/scene/terrain``: the terrain profile under each wheel track, once;
- ``/log``: every firmware mode transition (error level for FAULT, warning for SAFE), and a
  warning whenever a leg's estimate turns invalid or its controller falls back (and back).

Poses are (x, y, z, roll, pitch, yaw) with ZYX angles (paper Eq. 1). The view is decimated to
``[scene] rate_hz`` of sim time (tools/foxglove/foxglove.toml); the JSON channels keep every cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import foxglove.messages as fm
import numpy as np

from tools.foxglove.view_config import ViewConfig, load_view_config

TF_TRUTH = "/tf/truth"
TF_ESTIMATE = "/tf/estimate"
SCENE_ROBOT = "/scene/robot"
SCENE_TERRAIN = "/scene/terrain"
LOG = "/log"
WORLD = "world"
_LEVELS = {"FAULT": fm.LogLevel.Error, "SAFE": fm.LogLevel.Warning}


@dataclass(frozen=True)
class RobotShape:
    """What the drawing needs of the robot (SI units, frames of docs/conventions.md)."""

    leg_offsets: np.ndarray  # (n, 3) origins of A in R
    a: np.ndarray  # (6, 3) base joints in A
    b: np.ndarray  # (6, 3) plate joints in B
    wheel_radius_m: float
    axle_offset_m: float  # wheel axle below B's origin
    body_size_m: tuple[float, float]  # wheelbase, track
    force_limit_n: float
    terrain: tuple[np.ndarray, np.ndarray] | None = None  # x (m), z (2, n) left/right

    @classmethod
    def from_plant(cls, params: Any, n_legs: int, terrain: Any = None) -> RobotShape:
        """From `plant.params.RobotParams` (and a `plant.terrain.Terrain` for the whole robot)."""
        return cls(
            leg_offsets=params.body.leg_offsets()[:n_legs],
            a=np.asarray(params.geometry.a),
            b=np.asarray(params.geometry.b),
            wheel_radius_m=params.wheel.radius_m,
            axle_offset_m=params.wheel.axle_offset_m,
            body_size_m=(params.body.wheelbase_m, params.body.track_m),
            force_limit_n=params.actuator.force_limit_n,
            terrain=None if terrain is None else (terrain.x_m, terrain.z_m),
        )


def quaternion(roll: float, pitch: float, yaw: float) -> fm.Quaternion:
    """Unit quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (paper Eq. 1)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return fm.Quaternion(
        x=sr * cp * cy - cr * sp * sy,
        y=cr * sp * cy + sr * cp * sy,
        z=cr * cp * sy - sr * sp * cy,
        w=cr * cp * cy + sr * sp * sy,
    )


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (paper Eq. 1)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def estimate_frames(n_legs: int) -> list[str]:
    """The frames `/tf/estimate` defines, leg by leg: leg base, plate, wheel."""
    return [f"est/leg{i}{part}" for i in range(n_legs) for part in ("", "/plate", "/wheel")]


def _stamp(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _pose(p: Sequence[float], q: fm.Quaternion | None = None) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=p[0], y=p[1], z=p[2]),
                   orientation=q or fm.Quaternion(x=0, y=0, z=0, w=1))


def _tf(ts: fm.Timestamp, parent: str, child: str, pose6: Sequence[float]) -> fm.FrameTransform:
    return fm.FrameTransform(
        timestamp=ts, parent_frame_id=parent, child_frame_id=child,
        translation=fm.Vector3(x=pose6[0], y=pose6[1], z=pose6[2]),
        rotation=quaternion(pose6[3], pose6[4], pose6[5]),
    )


def force_colour(f: float, limit: float) -> fm.Color:
    """Blue (pulling at the limit) .. grey (0) .. red (pushing at the limit)."""
    t = max(-1.0, min(1.0, f / limit))
    return fm.Color(r=0.5 + 0.5 * max(t, 0.0), g=0.5 - 0.4 * abs(t), b=0.5 + 0.5 * max(-t, 0.0),
                    a=1.0)


class RobotScene:
    """Builds the 3D view from the messages the recorder already sees (see module docstring)."""

    def __init__(self, shape: RobotShape, config: ViewConfig | None = None) -> None:
        self.shape = shape
        self.cfg = config or load_view_config()
        self.step_ns = round(1e9 / self.cfg.scene_rate_hz)
        n = len(shape.leg_offsets)
        self._est: list[Sequence[float] | None] = [None] * n
        self._est_names = estimate_frames(n)
        self._wheel = (0.0, 0.0, -shape.axle_offset_m, 0.0, 0.0, 0.0)
        # what does not change from frame to frame, built once (the SDK's objects are immutable)
        n_bins = self.cfg.force_colours - 1
        self._palette = [force_colour((2.0 * i / n_bins - 1.0) * shape.force_limit_n,
                                      shape.force_limit_n) for i in range(n_bins + 1)]
        grey = fm.Color(r=0.6, g=0.6, b=0.65, a=0.6)
        origin = _pose((0, 0, 0))
        d, w = 2 * self.cfg.plate_radius_m, 2 * shape.wheel_radius_m
        axle = quaternion(math.pi / 2, 0.0, 0.0)  # cylinder axis (z) along the axle (y)
        self._k = {
            "origin": origin,
            "a": [fm.Point3(x=v[0], y=v[1], z=v[2]) for v in shape.a.tolist()],
            "body": [fm.CubePrimitive(pose=origin, size=fm.Vector3(
                x=shape.body_size_m[0], y=shape.body_size_m[1], z=self.cfg.body_height_m),
                color=grey)],
            "plate": [fm.CylinderPrimitive(pose=origin, size=fm.Vector3(x=d, y=d, z=0.01),
                                           bottom_scale=1, top_scale=1, color=grey)],
            "wheel": [fm.CylinderPrimitive(
                pose=_pose((0, 0, 0), axle), size=fm.Vector3(x=w, y=w, z=self.cfg.wheel_width_m),
                bottom_scale=1, top_scale=1, color=fm.Color(r=0.1, g=0.1, b=0.1, a=1))],
        }

    # -- messages -----------------------------------------------------------------------------
    def truth_transforms(self, t_ns: int, truth: dict) -> fm.FrameTransforms:
        ts = _stamp(t_ns)
        out = [_tf(ts, WORLD, "body", truth["body_pose"])]
        for i, leg in enumerate(truth["legs"]):
            out.append(_tf(ts, "body", f"leg{i}", [*self.shape.leg_offsets[i], 0, 0, 0]))
            out.append(_tf(ts, f"leg{i}", f"leg{i}/plate", leg["plate_pose"]))
            out.append(_tf(ts, f"leg{i}/plate", f"leg{i}/wheel", self._wheel))
        return fm.FrameTransforms(transforms=out)

    def estimate_transforms(self, t_ns: int) -> fm.FrameTransforms | None:
        ts = _stamp(t_ns)
        out = []
        for i, pose in enumerate(self._est):
            if pose is None:
                continue
            base, plate, wheel = self._est_names[3 * i: 3 * i + 3]
            out.append(_tf(ts, "body", base, [*self.shape.leg_offsets[i], 0, 0, 0]))
            out.append(_tf(ts, base, plate, pose))
            out.append(_tf(ts, plate, wheel, self._wheel))
        return fm.FrameTransforms(transforms=out) if out else None

    def robot(self, t_ns: int, truth: dict) -> fm.SceneUpdate:
        sh, k, ts = self.shape, self._k, _stamp(t_ns)
        ents = [fm.SceneEntity(timestamp=ts, frame_id="body", id="body", frame_locked=True,
                               cubes=k["body"])]
        for i, leg in enumerate(truth["legs"]):
            p = leg["plate_pose"]
            joints = (np.asarray(p[:3]) + sh.b @ rotation(p[3], p[4], p[5]).T).tolist()
            points, colours = [], []
            for j in range(6):
                c = self._palette[self._bin(leg["strut_forces"][j])]
                points += [k["a"][j], fm.Point3(x=joints[j][0], y=joints[j][1], z=joints[j][2])]
                colours += [c, c]
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=f"leg{i}", id=f"leg{i}/struts", frame_locked=True,
                lines=[fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineList, pose=k["origin"],
                    thickness=self.cfg.strut_width_px, scale_invariant=True, points=points,
                    colors=colours)],
            ))
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=f"leg{i}/plate", id=f"leg{i}/plate",
                                       frame_locked=True, cylinders=k["plate"]))
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=f"leg{i}/wheel", id=f"leg{i}/wheel",
                                       frame_locked=True, cylinders=k["wheel"]))
        return fm.SceneUpdate(entities=ents)

    def _bin(self, f: float) -> int:
        n = len(self._palette) - 1
        t = max(-1.0, min(1.0, f / self.shape.force_limit_n))
        return round((t + 1.0) * 0.5 * n)

    def terrain(self, t_ns: int) -> fm.SceneUpdate | None:
        if self.shape.terrain is None:
            return None
        x, z = self.shape.terrain
        y = 0.5 * self.shape.body_size_m[1]
        lines = [
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=3,
                scale_invariant=True,
                points=[fm.Point3(x=float(xi), y=side_y, z=float(zi)) for xi, zi in zip(x, zs,
                                                                                      strict=True)],
                color=fm.Color(r=0.3, g=0.7, b=0.3, a=1))
            for side_y, zs in ((y, z[0]), (-y, z[1]))
        ]
        return fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=_stamp(t_ns), frame_id=WORLD, id="terrain", frame_locked=True, lines=lines)])

    @staticmethod
    def mode_log(t_ns: int, msg: dict) -> fm.Log:
        mode = msg.get("mode", "?")
        text = f"mode {msg.get('previous') or '-'} -> {mode}: {msg.get('reason', '')}"
        return fm.Log(timestamp=_stamp(t_ns), level=_LEVELS.get(mode, fm.LogLevel.Info),
                      message=text, name="firmware")

    @staticmethod
    def warning_log(t_ns: int, text: str) -> fm.Log:
        return fm.Log(timestamp=_stamp(t_ns), level=fm.LogLevel.Warning, message=text,
                      name="firmware")

    # -- inputs -------------------------------------------------------------------------------
    def set_estimate(self, leg: int, pose: Sequence[float]) -> None:
        self._est[leg] = list(pose)


CHANNEL_TYPES = {
    TF_TRUTH: fm.FrameTransforms, TF_ESTIMATE: fm.FrameTransforms,
    SCENE_ROBOT: fm.SceneUpdate, SCENE_TERRAIN: fm.SceneUpdate, LOG: fm.Log,
}
