"""Closed-loop tests of the cascade on the real JSBSim F450 (no mocks).

Bounds stated per test; numbers measured at the time of writing are in the comments.
"""

import math

import numpy as np
import pytest

from sim_bridge.controller import ControlTarget, Controller, ControllerConfig
from sim_bridge.fdm import DT_S
from sim_bridge.vehicle import Vehicle


@pytest.fixture(scope="module")
def vehicle():
    return Vehicle()


def _hover(v, z=-10.0, yaw=0.0, config=None):
    if config is not None:
        v.set_config(config)
    else:
        v.set_config(ControllerConfig())
    v.reset((0.0, 0.0, z), yaw, airborne=True)
    return v


def _trace(v, target, seconds):
    """Run ``seconds`` in single physics steps; return (t, 12 kinematics columns)."""
    v.controller.set_target(target)
    out = np.empty((int(round(seconds / DT_S)), 12))
    for k in range(out.shape[0]):
        v.step(None, DT_S)
        out[k] = v.fdm.read_kinematics()
    t = (np.arange(out.shape[0]) + 1) * DT_S
    return t, out


def _step_metrics(t, y, amp):
    """90 % rise time (s), overshoot (fraction of amp), steady-state error over the last 1 s."""
    frac = y / amp
    rise = t[np.argmax(frac >= 0.9)] if np.any(frac >= 0.9) else math.inf
    overshoot = max(0.0, frac.max() - 1.0)
    sse = np.abs(y[t > t[-1] - 1.0] - amp).max()
    return rise, overshoot, sse


@pytest.mark.parametrize(
    "axis,amp,rise_max_s",
    [
        (0, 2.0, 1.5),   # north: measured rise 0.63 s, overshoot 2.9 %, sse < 0.01
        (1, -2.0, 1.5),  # east
        (2, 1.0, 1.0),   # down: measured rise 0.26 s, overshoot ~7 %
        (2, -1.0, 1.0),  # up
    ],
)
def test_velocity_step_response_ned(vehicle, axis, amp, rise_max_s):
    _hover(vehicle)
    vel = [0.0, 0.0, 0.0]
    vel[axis] = amp
    t, k = _trace(vehicle, ControlTarget.velocity(vel), 5.0)
    rise, overshoot, sse = _step_metrics(t, k[:, 3 + axis], amp)
    assert rise < rise_max_s
    assert overshoot < 0.15
    assert sse < 0.05
    # The other axes stay quiet.
    for other in {0, 1, 2} - {axis}:
        assert np.abs(k[:, 3 + other]).max() < 0.2  # measured ≤ 0.11 (z during a tilt)


def test_position_hold_drift_under_10cm(vehicle):
    _hover(vehicle, z=-3.0)
    start = vehicle.state.position_ned_m.copy()
    t, k = _trace(vehicle, ControlTarget.hold(start, 0.0), 10.0)
    drift = np.linalg.norm(k[:, 0:3] - start, axis=1).max()
    assert drift < 0.1


def test_position_step_settles(vehicle):
    _hover(vehicle, z=-5.0)
    t, k = _trace(vehicle, ControlTarget.hold((3.0, -2.0, -6.0), 0.0), 10.0)
    err = np.linalg.norm(k[-1, 0:3] - np.array([3.0, -2.0, -6.0]))
    assert err < 0.05


@pytest.mark.parametrize("rate", [math.pi / 6, -math.pi / 6])
def test_yaw_rate_tracking(vehicle, rate):
    _hover(vehicle)
    t, k = _trace(vehicle, ControlTarget.velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=rate), 5.0)
    r = k[t > 1.5, 11]
    assert abs(r.mean() - rate) < 0.1 * abs(rate)
    assert np.abs(r - rate).max() < 0.1 * abs(rate)
    # Yaw advanced by about rate × time (unwrapped).
    yaw = np.unwrap(k[:, 8])
    assert abs((yaw[-1] - yaw[0]) - rate * (t[-1] - t[0])) < 0.25


def test_yaw_rate_is_limited(vehicle):
    _hover(vehicle)
    t, k = _trace(vehicle, ControlTarget.velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=3.0), 4.0)
    assert np.abs(k[:, 11]).max() < math.radians(45.0) * 1.1


def test_yaw_heading_target(vehicle):
    _hover(vehicle)
    t, k = _trace(vehicle, ControlTarget.hold((0.0, 0.0, -10.0), yaw_rad=-2.0), 8.0)
    err = (k[-1, 8] - (-2.0) + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < 0.02
    assert np.abs(k[:, 11]).max() < math.radians(45.0) * 1.1


@pytest.mark.parametrize("tilt_deg", [35.0, 20.0])
def test_tilt_limit(vehicle, tilt_deg):
    cfg = ControllerConfig(tilt_max_rad=math.radians(tilt_deg), xy_vel_max_m_s=8.0)
    _hover(vehicle, config=cfg)
    t, k = _trace(vehicle, ControlTarget.velocity((8.0, 0.0, 0.0)), 4.0)
    tilt = np.degrees(np.arccos(np.cos(k[:, 6]) * np.cos(k[:, 7])))
    assert tilt.max() < tilt_deg + 3.0
    assert tilt.max() > tilt_deg - 5.0  # the limit was actually reached
    assert np.abs(k[:, 5]).max() < 0.3  # altitude held while tilted


def test_horizontal_speed_limit(vehicle):
    _hover(vehicle)
    # Velocity target above the limit and a far position target: both clipped to 5 m/s.
    t, k = _trace(vehicle, ControlTarget.velocity((9.0, 9.0, 0.0)), 4.0)
    assert np.hypot(k[:, 3], k[:, 4]).max() < 5.0 * 1.05
    t, k = _trace(vehicle, ControlTarget.hold((60.0, 0.0, -10.0)), 6.0)
    speed = np.hypot(k[:, 3], k[:, 4])
    assert speed.max() < 5.0 * 1.05
    assert speed[-1] > 4.5


def test_vertical_speed_limits(vehicle):
    _hover(vehicle, z=-30.0)
    t, k = _trace(vehicle, ControlTarget.hold((0.0, 0.0, -60.0)), 6.0)
    assert k[:, 5].min() > -3.0 * 1.05
    assert k[-1, 5] < -2.7
    t, k = _trace(vehicle, ControlTarget.hold((0.0, 0.0, -10.0)), 8.0)
    assert k[:, 5].max() < 1.5 * 1.05
    assert k[-1, 5] > 1.3


def test_runtime_config_update(vehicle):
    _hover(vehicle)
    vehicle.set_config(vehicle.config.replace(xy_vel_max_m_s=2.0))
    t, k = _trace(vehicle, ControlTarget.velocity((5.0, 0.0, 0.0)), 4.0)
    assert np.hypot(k[:, 3], k[:, 4]).max() < 2.0 * 1.05
    assert k[-1, 3] > 1.9
    with pytest.raises(TypeError):
        vehicle.config.replace(no_such_field=1.0)


def test_body_frame_velocity_rotated_by_yaw(vehicle):
    yaw = math.radians(90.0)
    _hover(vehicle, yaw=yaw)
    s = vehicle.state
    target = ControlTarget.body_velocity(2.0, 0.0, 0.0, yaw_now_rad=s.euler_rad[2])
    t, k = _trace(vehicle, target, 4.0)
    # Forward with heading east = +east.
    assert abs(k[-1, 4] - 2.0) < 0.05
    assert abs(k[-1, 3]) < 0.05
    # Right with heading 30°.
    yaw = math.radians(30.0)
    _hover(vehicle, yaw=yaw)
    target = ControlTarget.body_velocity(0.0, 1.0, 0.0, yaw_now_rad=yaw)
    t, k = _trace(vehicle, target, 4.0)
    assert abs(k[-1, 3] - (-math.sin(yaw))) < 0.05
    assert abs(k[-1, 4] - math.cos(yaw)) < 0.05


def test_nan_axes_hold_zero_velocity(vehicle):
    _hover(vehicle)
    # Only x is position-controlled; y and z have nothing → zero velocity.
    tgt = ControlTarget(position_ned_m=(2.0, math.nan, math.nan))
    t, k = _trace(vehicle, tgt, 6.0)
    assert abs(k[-1, 0] - 2.0) < 0.05
    assert np.abs(k[:, 4]).max() < 0.05
    assert np.abs(k[:, 5]).max() < 0.1


def test_controller_is_pure_floats_and_deterministic():
    c1, c2 = Controller(), Controller()
    kin = (0.1, -0.2, -3.0, 0.5, 0.0, 0.1, 0.05, -0.02, 1.0, 0.1, 0.0, -0.1)
    c1.set_target(ControlTarget.velocity((1.0, 0.0, 0.0), 0.2))
    c2.set_target(ControlTarget.velocity((1.0, 0.0, 0.0), 0.2))
    for _ in range(10):
        a, b = c1.update(kin), c2.update(kin)
        assert a == b
        assert all(type(x) is float for x in a)
