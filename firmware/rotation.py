"""ZYX Euler angles: the rotation matrix of paper Eq. (1) and the Euler-rate map.

Convention (docs/conventions.md): `R = Rz(yaw) @ Ry(pitch) @ Rx(roll)` maps vectors of the moving
frame B into the base frame A (the paper's ^A R_B). Roll is about x, pitch about y, yaw about z.
The paper's prose calls phi_x "pitch" and phi_y "roll"; the matrix it prints is exactly ours with
phi_x = roll, phi_y = pitch, phi_z = yaw, so only the names differ.

Angles in rad, angular velocity in rad/s. Scalar trigonometry uses `math` (faster than numpy on
scalars, and these run several times per 3 ms control cycle).
"""

from __future__ import annotations

import math

import numpy as np

from firmware.errors import KinematicsError


def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """^A R_B of paper Eq. (1), (3,3), for ZYX angles in rad."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def euler_rate_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """T(euler), (3,3), with omega_A = T @ (roll_dot, pitch_dot, yaw_dot), rad/s.

    For R = Rz Ry Rx the angular velocity in A is yaw_dot * z + pitch_dot * Rz y +
    roll_dot * Rz Ry x; the columns of T are those three axes. det T = cos(pitch): singular at
    pitch = +-pi/2 (gimbal lock). Roll does not enter; it is taken for a uniform signature.
    """
    del roll
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, -sy, 0.0],
            [sy * cp, cy, 0.0],
            [-sp, 0.0, 1.0],
        ]
    )


def euler_rate_matrix_inv(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """T(euler)^-1, (3,3): euler_dot = T^-1 @ omega_A (the U_p block of paper Eq. 11).

    Raises `KinematicsError` at gimbal lock (|cos(pitch)| < 1e-12), where Euler rates are undefined.
    """
    del roll
    cp, sp = math.cos(pitch), math.sin(pitch)
    if abs(cp) < 1e-12:
        raise KinematicsError(f"Euler rates undefined at pitch = {pitch:.6g} rad (gimbal lock)")
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy / cp, sy / cp, 0.0],
            [-sy, cy, 0.0],
            [cy * sp / cp, sy * sp / cp, 1.0],
        ]
    )


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix of paper Eq. (6'): skew(v) @ w == cross(v, w)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def euler_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a rotation matrix of paper Eq. (1); pitch in [-pi/2, pi/2].

    At gimbal lock (|R[2,0]| = 1) roll and yaw are not separable; yaw is then set to 0.
    """
    sp = -float(R[2, 0])
    pitch = math.asin(max(-1.0, min(1.0, sp)))
    if abs(sp) > 1.0 - 1e-12:
        # only roll - yaw (or roll + yaw) is defined; put it all in roll
        return math.atan2(-float(R[1, 2]), float(R[1, 1])), pitch, 0.0
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw
