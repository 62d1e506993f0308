"""sim/position_control.py against PX4's PositionControl definition, and the autopilot core
flying position / velocity setpoints in OFFBOARD through it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from sim.autopilot import Autopilot, AutopilotConfig
from sim.modes import Mode
from sim.position_control import PositionController, PositionGains, PositionSetpoint, attitude_of_thrust, limit_tilt
from sim.vehicle import VehicleParams, VehicleState

NAN = math.nan
G = 9.81
K = PositionGains()  # PX4's defaults
DT = 0.01
PARAMS = VehicleParams()
T_MAX = 2.5 * PARAMS.weight_n


def test_hover_at_the_setpoint_is_hover_thrust_straight_up():
    pc = PositionController(G)
    thr = pc.thrust_vector(PositionSetpoint(p_enu_m=(1.0, 2.0, 3.0)), (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), K, DT)
    assert thr == pytest.approx([0.0, 0.0, K.thr_hover])


def test_position_error_gives_p_times_p_velocity_and_pid_acceleration():
    """1 m below the setpoint: v_sp = MPC_Z_P * 1; a_z = MPC_Z_VEL_P_ACC * v_sp; thrust = h (1 + a_z / g)."""
    pc = PositionController(G)
    thr = pc.thrust_vector(PositionSetpoint(p_enu_m=(0.0, 0.0, 1.0)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert pc.v_sp_enu_mps[2] == pytest.approx(K.z_p * 1.0)
    assert pc.a_sp_enu_mps2[2] == pytest.approx(K.z_vel_p * K.z_p)
    assert thr[2] == pytest.approx(K.thr_hover * (1 + K.z_vel_p * K.z_p / G))
    assert pc.vel_int[2] == pytest.approx(K.z_p * K.z_vel_i * DT)  # I integrates the velocity error


def test_velocity_limits_and_feed_forward():
    pc = PositionController(G)
    pc.thrust_vector(PositionSetpoint(p_enu_m=(100.0, 0.0, 100.0)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert pc.v_sp_enu_mps[0] == pytest.approx(K.xy_vel_max_mps) and pc.v_sp_enu_mps[2] == pytest.approx(K.z_vel_max_up_mps)
    pc.thrust_vector(PositionSetpoint(p_enu_m=(0.0, 0.0, -100.0)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert pc.v_sp_enu_mps[2] == pytest.approx(-K.z_vel_max_dn_mps)
    sp = PositionSetpoint(p_enu_m=(1.0, 0.0, 0.0), v_enu_mps=(0.5, 0.0, 0.0))  # P part plus the feed-forward
    pc.thrust_vector(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert pc.v_sp_enu_mps[0] == pytest.approx(0.5 + K.xy_p)


def test_tilt_is_limited_to_mpc_tiltmax_air_and_thrust_to_mpc_thr_max():
    pc = PositionController(G)
    sp = PositionSetpoint(v_enu_mps=(0.0, 0.0, 0.0), a_enu_mps2=(50.0, 0.0, 0.0))
    thr = pc.thrust_vector(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert math.degrees(math.atan2(thr[0], thr[2])) == pytest.approx(K.tilt_max_deg)
    sp = PositionSetpoint(v_enu_mps=(0.0, 0.0, 0.0), a_enu_mps2=(0.0, 0.0, 100.0))
    thr = PositionController(G).thrust_vector(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert math.sqrt(sum(t * t for t in thr)) == pytest.approx(K.thr_max)
    sp = PositionSetpoint(v_enu_mps=(0.0, 0.0, 0.0), a_enu_mps2=(0.0, 0.0, -100.0))
    assert PositionController(G).thrust_vector(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)[2] == pytest.approx(K.thr_min)
    assert limit_tilt((0.0, 0.0, -1.0), math.radians(30))[2] == pytest.approx(math.cos(math.radians(30)))


def test_vertical_integral_stops_at_the_thrust_limit():
    pc = PositionController(G)
    # descending faster than the feed-forward lets MPC_THR_MIN: the error would wind the integral
    sp = PositionSetpoint(v_enu_mps=(0.0, 0.0, -1.0), a_enu_mps2=(0.0, 0.0, -50.0))
    for _ in range(10):
        pc.thrust_vector(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, DT)
    assert pc.vel_int[2] == 0.0


def test_attitude_of_thrust_is_34_at_the_yaw():
    att, thrust = attitude_of_thrust((0.0, 0.0, 0.4), 0.3, T_MAX, PARAMS.mass_kg)
    assert thrust == pytest.approx(0.4 * T_MAX) and att == pytest.approx((0.0, 0.3, 0.0))
    att, _ = attitude_of_thrust((0.1, 0.0, 0.4), 0.0, T_MAX, PARAMS.mass_kg)  # east: theta = atan(x / z)
    assert att[0] == pytest.approx(math.atan2(0.1, 0.4)) and att[2] == pytest.approx(0.0)


@pytest.mark.parametrize("sp, says", [
    (PositionSetpoint(p_enu_m=(0.0, 0.0, NAN)), "no setpoint for axis z"),
    (PositionSetpoint(p_enu_m=(0.0, NAN, 0.0), v_enu_mps=(NAN, 0.0, NAN)), "position x and y not paired"),
    (PositionSetpoint(), "no setpoint for axis x")])
def test_input_valid_as_px4(sp, says):
    assert sp.refusal() == says


def make(initial=None) -> Autopilot:
    cfg = AutopilotConfig(params=PARAMS, initial=initial or VehicleState(p_enu_m=np.array([1.0, 2.0, 10.0])),
                          gains=AttitudeGains(), diff=DifferentiatorParams(), inner_rate_hz=1000.0,
                          outer_rate_hz=100.0, thrust_full_scale_n=T_MAX)
    return Autopilot(cfg)


def fly(ap: Autopilot, sp: PositionSetpoint, seconds: float) -> None:
    for _ in range(int(seconds * 100)):
        assert ap.offer_position_setpoint(sp) is None
        ap.step(10)


def test_core_flies_a_position_target_in_offboard_after_one_setpoint():
    ap = make()
    sp = PositionSetpoint(p_enu_m=(1.0, 2.0, 15.0))
    assert ap.offer_position_setpoint(sp) is None
    assert ap.request_mode(Mode.OFFBOARD) is None and ap.arm() is None
    fly(ap, sp, 10.0)
    np.testing.assert_allclose(ap.state.p_enu_m, [1.0, 2.0, 15.0], atol=0.1)
    sp = PositionSetpoint(p_enu_m=(1.0, 7.0, 15.0))  # 5 m north (ENU y)
    fly(ap, sp, 10.0)
    np.testing.assert_allclose(ap.state.p_enu_m, [1.0, 7.0, 15.0], atol=0.1)


def test_core_flies_a_velocity_target_and_counts_refusals():
    ap = make()
    sp = PositionSetpoint(v_enu_mps=(1.0, 0.0, 0.5))
    assert ap.offer_position_setpoint(sp) is None
    ap.request_mode(Mode.OFFBOARD)
    ap.arm()
    fly(ap, sp, 6.0)
    np.testing.assert_allclose(ap.state.v_enu_mps, [1.0, 0.0, 0.5], atol=0.05)
    before = ap.state.p_enu_m.copy()
    assert ap.offer_position_setpoint(PositionSetpoint(v_enu_mps=(1.0, NAN, 0.0))) is not None
    assert ap.rejected["position target: no setpoint for axis y"] == 1
    ap.step(10)
    assert ap.position_target == sp  # the refused one is never flown
    assert ap.state.p_enu_m[0] > before[0]


def test_attitude_target_echo_flying_a_position_target_is_the_controllers():
    ap = make()
    sp = PositionSetpoint(p_enu_m=(1.0, 2.0, 10.0))
    ap.offer_position_setpoint(sp)
    ap.request_mode(Mode.OFFBOARD)
    ap.arm()
    fly(ap, sp, 0.5)
    q, thrust = ap.offboard_setpoint
    assert thrust == pytest.approx(ap.target.thrust_n / T_MAX) and abs(sum(c * c for c in q) - 1.0) < 1e-9


def test_hold_takeoff_and_land_fly_on_the_position_controller():
    """TAKEOFF climbs MIS_TAKEOFF_ALT then holds; LAND descends at MPC_LAND_SPEED, level."""
    ap = make()
    assert ap.request_mode(Mode.TAKEOFF) is None and ap.arm() is None
    for _ in range(1000):
        ap.step(10)
    assert ap.mode is Mode.HOLD
    np.testing.assert_allclose(ap.state.p_enu_m, [1.0, 2.0, 10.0 + ap.params["MIS_TAKEOFF_ALT"]], atol=0.15)
    assert ap.params.set("MPC_LAND_SPEED", 0.5) is None
    ap.request_mode(Mode.LAND)
    for _ in range(400):
        ap.step(10)
    assert ap.state.v_enu_mps[2] == pytest.approx(-0.5, abs=0.02)
    assert ap.state.p_enu_m[:2] == pytest.approx([1.0, 2.0], abs=0.05)
