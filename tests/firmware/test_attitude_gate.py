"""firmware/attitude.py: the accelerometer gate of the complementary filter (the body's own
acceleration is not read as tilt; a true tilt and a gyro bias are still handled)."""

import math

import numpy as np
import pytest

from firmware.attitude import AttitudeFilter, AttitudeParams
from firmware.params import load_params

G = 9.81
DT = 0.003
GATE = load_params().attitude.accel_gate_rad


def _accel(pitch: float, a_fwd: float = 0.0) -> np.ndarray:
    """Specific force in the body frame of a body pitched `pitch` accelerating `a_fwd` forward."""
    return np.array([a_fwd * math.cos(pitch) - G * math.sin(pitch), 0.0,
                     a_fwd * math.sin(pitch) + G * math.cos(pitch)])


def _ramp_error(gate: float) -> float:
    """Largest |pitch error| (rad) over a 1 m/s² drive ramp of 0.5 s, level body, tau 4 s."""
    f = AttitudeFilter(AttitudeParams(tau_s=4.0, accel_gate_rad=gate))
    f.update(np.zeros(3), _accel(0.0), DT)
    worst = 0.0
    for k in range(round(3.0 / DT)):
        a = 1.0 if k * DT < 0.5 else 0.0
        f.update(np.zeros(3), _accel(0.0, a), DT)
        worst = max(worst, abs(f.pitch))
    return worst


def test_drive_acceleration_is_not_read_as_pitch():
    ungated = _ramp_error(math.inf)
    assert ungated == pytest.approx(math.atan(1 / G) * (1 - math.exp(-0.5 / 4.0)), rel=0.05)
    assert _ramp_error(GATE) < 0.1 * ungated


def test_true_tilt_followed_and_gyro_bias_bounded():
    f = AttitudeFilter(AttitudeParams(tau_s=4.0, accel_gate_rad=GATE))
    f.update(np.zeros(3), _accel(0.0), DT)
    bias = 1e-3  # rad/s on the pitch rate, not removed
    pitch = 0.0
    for k in range(round(60.0 / DT)):
        rate = 0.02 if k * DT < 2.0 else 0.0  # tilt to 0.04 rad in 2 s, then hold
        pitch += rate * DT
        f.update(np.array([0.0, rate + bias, 0.0]), _accel(pitch), DT)
    # steady error of a bias through the gate: the innovation d with d/(1+(d/g)²) = b tau
    assert abs(f.pitch - pitch) < 2 * bias * 4.0
    assert f.pitch == pytest.approx(0.04, abs=0.01)
