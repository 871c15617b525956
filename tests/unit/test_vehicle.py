"""Vehicle-level tests on the real JSBSim F450 (no mocks): resets, arming, takeoff/landing
with land detection, crashes, frames and geodesy, determinism, silence on load."""

import math

import numpy as np
import pytest

from sim_bridge.controller import ControlTarget
from sim_bridge.fdm import DT_S, HOVER_THROTTLE, FlightDynamics, VehicleState
from sim_bridge.vehicle import Vehicle


@pytest.fixture(scope="module")
def vehicle():
    return Vehicle()


def test_load_is_silent(capfd):
    FlightDynamics()
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_airborne_reset_sag_under_5cm(vehicle):
    s = vehicle.reset((1.0, 2.0, -5.0), 0.5, airborne=True)
    assert vehicle.armed and not vehicle.landed and not s.on_ground
    np.testing.assert_allclose(s.position_ned_m, (1.0, 2.0, -5.0), atol=1e-6)
    assert abs(s.euler_rad[2] - 0.5) < 1e-9
    assert np.all(s.motor_throttle > 0.3)  # rotors already at speed
    z = [vehicle.step(None, DT_S).position_ned_m[2] for _ in range(240)]
    assert max(abs(v + 5.0) for v in z) < 0.05  # measured ≈ 0.2 mm


def test_fdm_hover_throttle_holds_without_controller():
    f = FlightDynamics()
    f.reset((0.0, 0.0, -5.0), 0.0, airborne=True)
    z = []
    for _ in range(60):
        f.set_motors(HOVER_THROTTLE, HOVER_THROTTLE, HOVER_THROTTLE, HOVER_THROTTLE)
        f.step()
        z.append(f.read_kinematics()[2])
    assert max(abs(v + 5.0) for v in z) < 0.05


def test_ground_reset_rests_on_gear(vehicle):
    s = vehicle.reset((4.0, -3.0, 0.0), -1.0, airborne=False)
    assert isinstance(s, VehicleState)
    assert s.on_ground and vehicle.landed and not vehicle.armed
    assert abs(s.position_ned_m[2]) < 0.01
    s = vehicle.step(None, 2.0)
    assert abs(s.position_ned_m[2]) < 0.01
    assert np.linalg.norm(s.velocity_ned_m_s) < 0.01
    assert np.all(s.motor_throttle == 0.0)
    assert s.on_ground and vehicle.landed


def test_state_shapes_units_and_geodesy(vehicle):
    s = vehicle.reset((100.0, 50.0, -10.0), math.radians(30.0), airborne=True)
    for name, shape in [("position_ned_m", (3,)), ("velocity_ned_m_s", (3,)),
                        ("euler_rad", (3,)), ("quaternion_wxyz", (4,)),
                        ("body_rates_frd_rad_s", (3,)), ("accel_frd_m_s2", (3,)),
                        ("motor_throttle", (4,))]:
        assert getattr(s, name).shape == shape, name
    assert abs(np.linalg.norm(s.quaternion_wxyz) - 1.0) < 1e-12
    w, x, y, z = s.quaternion_wxyz
    assert abs(2 * math.atan2(z, w) - math.radians(30.0)) < 1e-9  # pure yaw
    # Specific force in hover points up the body (-z in FRD) with about 1 g.
    assert abs(s.accel_frd_m_s2[2] + 9.8) < 0.3
    # 100 m north ≈ 0.000899° latitude; 50 m east at 47.4° ≈ 0.000663° longitude.
    assert abs((s.lat_deg - 47.397742) * 111_200 - 100.0) < 0.5
    assert abs((s.lon_deg - 8.545594) * 111_320 * math.cos(math.radians(47.4)) - 50.0) < 0.5
    assert abs(s.alt_amsl_m - 498.0) < 1e-6


def test_takeoff_then_land_with_landed_detection(vehicle):
    vehicle.reset((0.0, 0.0, 0.0), 0.0, airborne=False)
    vehicle.arm()
    s = vehicle.step(None, 1.0)
    assert vehicle.landed and np.all(s.motor_throttle < 0.1)  # idle on the ground
    target = ControlTarget.takeoff(0.0, 0.0, 2.5, climb_rate_m_s=1.5)
    zs, vzs = [], []
    for _ in range(80):
        s = vehicle.step(target, 0.1)
        zs.append(s.position_ned_m[2])
        vzs.append(s.velocity_ned_m_s[2])
    assert not vehicle.landed and not s.on_ground
    assert abs(s.position_ned_m[2] + 2.5) < 0.1
    assert min(vzs) > -1.5 * 1.1  # climb-rate limit respected
    assert min(zs) > -2.5 - 0.1  # no big overshoot
    assert np.linalg.norm(s.position_ned_m[:2]) < 0.1
    land = ControlTarget.land(0.0, 0.0, land_speed_m_s=0.7)
    t_landed = None
    for k in range(100):
        s = vehicle.step(land, 0.1)
        if vehicle.landed and t_landed is None:
            t_landed = s.time_s
    assert t_landed is not None
    assert s.on_ground and abs(s.position_ned_m[2]) < 0.02
    assert np.linalg.norm(s.position_ned_m[:2]) < 0.1
    assert np.all(s.motor_throttle < 0.1)
    vehicle.disarm()
    s = vehicle.step(None, 0.5)
    assert np.all(s.motor_throttle == 0.0) and vehicle.landed


def test_not_landed_while_hovering(vehicle):
    vehicle.reset((0.0, 0.0, -0.5), 0.0, airborne=True)
    for _ in range(30):
        vehicle.step(None, 0.1)
        assert not vehicle.landed


def test_kill_falls_and_stays(vehicle):
    vehicle.reset((0.0, 0.0, -20.0), 0.0, airborne=True)
    vehicle.kill()
    assert vehicle.killed and not vehicle.armed
    vehicle.arm()
    assert not vehicle.armed  # refused after a crash
    s = vehicle.step(None, 1.0)
    assert s.velocity_ned_m_s[2] > 5.0  # falling
    s = vehicle.step(None, 3.0)
    assert s.on_ground and abs(s.position_ned_m[2]) < 0.02
    z_then = s.position_ned_m.copy()
    s = vehicle.step(None, 2.0)
    np.testing.assert_allclose(s.position_ned_m, z_then, atol=1e-9)
    assert np.all(s.motor_throttle == 0.0) and vehicle.landed
    vehicle.reset((0.0, 0.0, -3.0), 0.0, airborne=True)
    assert not vehicle.killed and vehicle.armed


def test_disarm_in_air_cuts_motors(vehicle):
    vehicle.reset((0.0, 0.0, -3.0), 0.0, airborne=True)
    vehicle.disarm()
    s = vehicle.step(None, 0.5)
    assert np.all(s.motor_throttle == 0.0) and s.velocity_ned_m_s[2] > 1.0


def test_step_count_is_ceil_of_duration(vehicle):
    vehicle.reset((0.0, 0.0, -3.0), 0.0, airborne=True)
    vehicle.step(None, 0.2)
    assert vehicle.fdm.steps == 24
    vehicle.step(None, 0.201)
    assert vehicle.fdm.steps == 24 + 25
    vehicle.step(None, 0.0)
    assert vehicle.fdm.steps == 50
    assert abs(vehicle.time_s - 50 * DT_S) < 1e-12


def _fly_sequence(v):
    v.reset((0.0, 0.0, -5.0), 0.3, airborne=True)
    out = []
    for k in range(20):
        tgt = ControlTarget.body_velocity(2.0 * math.sin(k), 1.0, 0.3 * math.cos(k),
                                          yaw_now_rad=v.state.euler_rad[2],
                                          yaw_rate_rad_s=0.5 * math.sin(0.7 * k))
        s = v.step(tgt, 0.2)
        out.append(np.concatenate([s.position_ned_m, s.velocity_ned_m_s, s.quaternion_wxyz,
                                   s.body_rates_frd_rad_s, s.motor_throttle, [s.time_s]]))
    return np.array(out)


def test_determinism_bit_identical(vehicle):
    a = _fly_sequence(Vehicle())
    b = _fly_sequence(vehicle)  # a used vehicle, reset: same result
    c = _fly_sequence(vehicle)
    assert np.array_equal(a, b) and np.array_equal(b, c)


def test_reset_from_a_spare_instance_is_bit_identical(vehicle):
    """A JSBSim instance loaded ahead of time (prepare_spare, as the bridge does when idle)
    gives the reset exactly what a load at the reset gives; the spare is used once."""
    fresh = _fly_sequence(vehicle)
    fdm = vehicle.fdm
    assert vehicle.prepare_reset() and vehicle.reset_prepared and fdm.has_spare
    spare = fdm._spare
    prepared = _fly_sequence(vehicle)  # its reset takes the spare
    assert not fdm.has_spare and fdm._fdm is spare
    assert np.array_equal(fresh, prepared)
    assert vehicle.prepare_reset()
    assert not vehicle.prepare_reset()  # idempotent: one spare at most
    assert fdm._spare is not None and fdm._spare is not spare
    assert np.array_equal(_fly_sequence(vehicle), fresh)
