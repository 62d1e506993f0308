"""The pure autopilot core: modes, arming, offboard stream, failsafe timing, params."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import quaternion_ned_frd_from_euler
from bridge.mavlink.services import decode_param_value, encode_param_value
from sim.autopilot import Autopilot, AutopilotConfig
from sim.modes import Mode
from sim.inner_loop import InnerLoop
from sim.params import PARAM_TYPE_INT32, PARAM_TYPE_REAL32
from sim.vehicle import VehicleParams, VehicleState

PARAMS = VehicleParams()
T_MAX = 2.5 * PARAMS.weight_n


def make(initial=None, **kw) -> Autopilot:
    initial = initial or VehicleState(p_enu_m=np.array([1.0, 2.0, 10.0]))
    cfg = AutopilotConfig(params=PARAMS, initial=initial, gains=AttitudeGains(),
                          diff=DifferentiatorParams(), inner_rate_hz=1000.0, outer_rate_hz=100.0,
                          thrust_full_scale_n=T_MAX, sys_id=2, **kw)
    return Autopilot(cfg)


def level_q(yaw_ned_rad=0.0):
    return (math.cos(yaw_ned_rad / 2), 0.0, 0.0, math.sin(yaw_ned_rad / 2))


def hover(ap: Autopilot) -> float:
    return PARAMS.weight_n / T_MAX


def stream(ap: Autopilot, n: int, q=None, thrust=None) -> None:
    """n setpoints, one per outer period of sim time."""
    for _ in range(n):
        assert ap.offer_attitude_setpoint(q or level_q(math.pi / 2), hover(ap) if thrust is None else thrust) is None
        ap.step(ap.steps_per_outer)


def test_custom_mode_encoding_matches_px4():
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert Mode.LAND.custom_mode == (4 << 16) | (6 << 24)
    assert Mode.MANUAL.custom_mode == 1 << 16
    for m in Mode:
        assert Mode.from_custom_mode(m.custom_mode) is m
    assert Mode.from_px4(3, 0) is None  # POSCTL unsupported


def test_disarmed_vehicle_is_frozen_while_sim_time_runs():
    ap = make()
    x0 = ap.inner.x
    ap.step(2500)
    assert ap.t_s == pytest.approx(2.5)
    assert ap.inner.x == x0
    assert ap.inner.steps == 0


def test_hold_keeps_position_after_arming():
    ap = make(initial=VehicleState(p_enu_m=np.array([0.0, 0.0, -5.0]),
                                   att_rad=np.array([0.0, 0.3, 0.0])))
    assert ap.arm() is None and ap.mode is Mode.HOLD
    ap.step(5000)
    s = ap.state
    assert np.linalg.norm(s.p_enu_m - np.array([0.0, 0.0, -5.0])) < 0.05
    assert s.att_rad[1] == pytest.approx(0.3, abs=1e-3)


def test_offboard_refused_without_stream_and_allowed_after():
    ap = make()
    assert ap.request_mode(Mode.OFFBOARD) is not None
    assert ap.mode is Mode.HOLD
    stream(ap, 1)
    assert ap.request_mode(Mode.OFFBOARD) is None  # one fresh setpoint is enough (PX4's offboardCheck)
    assert ap.mode is Mode.OFFBOARD


def test_offboard_while_disarmed_then_arm_engages_at_once_and_matches_a_bare_inner_loop():
    """Lockstep engagement: no hold transient, the plant follows the setpoints exactly."""
    init = VehicleState(p_enu_m=np.array([0.0, 0.0, -5.0]))
    ap = make(initial=init)
    att_d = np.array([0.05, 0.0, -0.1])  # paper triple
    q = tuple(quaternion_ned_frd_from_euler(att_d))
    for _ in range(10):  # lockstep pre-engagement: sim time frozen, setpoints at t = 0
        assert ap.offer_attitude_setpoint(q, 0.45) is None
    assert ap.t_s == 0.0
    assert ap.request_mode(Mode.OFFBOARD) is None
    assert ap.arm() is None
    assert ap.engaged_at_s == 0.0
    ref = InnerLoop(PARAMS, AttitudeGains(), DifferentiatorParams(), init, 1e-3)
    for k in range(50):
        ap.offer_attitude_setpoint(q, 0.45)
        ap.step(10)
        ref.set_attitude_target(att_d, 0.45 * T_MAX)
        ref.advance(10)
    np.testing.assert_allclose(ap.inner.x, ref.x, rtol=0, atol=1e-9)
    assert ap.state.att_rad[2] < -0.05  # it rolled


def test_arming_in_offboard_refused_when_stream_stale():
    ap = make()
    stream(ap, 101)
    assert ap.request_mode(Mode.OFFBOARD) is None
    ap.step(100)  # 0.1 s, still fresh
    ap.step(1000)  # > COM_OF_LOSS_T: disarmed offboard falls back to hold
    assert ap.mode is Mode.HOLD
    ap.modes.mode = Mode.OFFBOARD  # force, to check the arm guard itself
    assert ap.arm() is not None and not ap.armed


def test_offboard_loss_goes_to_hold_after_loss_timeout_then_lands():
    ap = make()
    stream(ap, 101)
    ap.request_mode(Mode.OFFBOARD)
    ap.arm()
    stream(ap, 20)
    t_last = ap.t_s - 0.01  # time of the last accepted setpoint
    loss_t = ap.params["COM_OF_LOSS_T"]
    while ap.mode is Mode.OFFBOARD:
        ap.step(ap.steps_per_outer)
    assert ap.mode is Mode.HOLD and ap.failsafe
    assert loss_t < ap.failsafe_since_s - t_last <= loss_t + 0.0101  # first outer tick past it
    t_fs = ap.failsafe_since_s
    while ap.mode is Mode.HOLD:
        ap.step(ap.steps_per_outer)
    assert ap.mode is Mode.LAND
    assert ap.t_s - 0.01 - t_fs == pytest.approx(ap.params["COM_FAIL_ACT_T"], abs=0.0101)
    ap.step(5000)  # no ground plane: it lands where it started (its home), then disarms
    assert not ap.armed and ap.landed
    assert ap.state.p_enu_m[2] == pytest.approx(ap.ground.home_z_enu_m, abs=0.05)


def test_failsafe_action_hold_stays_in_hold_and_new_timeout_is_honoured():
    ap = make()
    assert ap.params.set("COM_OBL_RC_ACT", 5) is None
    assert ap.params.set("COM_OF_LOSS_T", 0.2) is None
    stream(ap, 101)
    ap.request_mode(Mode.OFFBOARD)
    ap.arm()
    t_last = ap.t_s - 0.01
    while ap.mode is Mode.OFFBOARD:
        ap.step(10)
    assert 0.2 < ap.failsafe_since_s - t_last <= 0.2101
    ap.step(10000)
    assert ap.mode is Mode.HOLD and ap.armed


def test_land_on_ground_plane_disarms():
    ap = make(initial=VehicleState(p_enu_m=np.array([0.0, 0.0, 1.0])), ground_z_enu_m=0.0)
    ap.arm()
    ap.request_mode(Mode.LAND)
    ap.step(6000)
    assert not ap.armed and ap.landed
    assert ap.state.p_enu_m[2] == pytest.approx(0.0)
    assert any("COM_DISARM_LAND" in text for _, text in ap.events)


def test_takeoff_climbs_then_holds():
    ap = make(initial=VehicleState(p_enu_m=np.array([0.0, 0.0, 0.0])), ground_z_enu_m=0.0)
    ap.request_mode(Mode.TAKEOFF)
    ap.arm()
    for _ in range(1000):
        ap.step(10)
        if ap.mode is Mode.HOLD:
            break
    assert ap.mode is Mode.HOLD
    assert ap.state.p_enu_m[2] == pytest.approx(2.5, abs=0.15)


@pytest.mark.parametrize("q, thrust, rates, reason", [
    ((math.nan, 0, 0, 1), 0.4, None, "non-finite quaternion"),
    ((1, 0, 0, math.inf), 0.4, None, "non-finite quaternion"),
    ((0, 0, 0, 0), 0.4, None, "zero quaternion"),
    ((0.9, 0, 0, 0), 0.4, None, "non-unit quaternion"),
    ((1, 0, 0, 0), 1.2, None, "thrust outside 0..1"),
    ((1, 0, 0, 0), -0.1, None, "thrust outside 0..1"),
    ((1, 0, 0, 0), math.nan, None, "non-finite thrust"),
    ((1, 0, 0, 0), 0.4, (0, math.nan, 0), "non-finite body rates"),
    (None, 0.4, (0.1, 0, 0), "rate-only setpoint unsupported"),
    (None, 0.4, None, "thrust-only setpoint before any attitude"),
])
def test_bad_setpoints_are_rejected_counted_and_move_nothing(q, thrust, rates, reason):
    ap = make()
    stream(ap, 101)
    ap.request_mode(Mode.OFFBOARD)
    ap.arm()
    if reason.startswith("thrust-only"):
        ap = make()
    before_sp, before_n = ap.offboard_setpoint, ap.accepted_setpoints
    assert ap.offer_attitude_setpoint(q, thrust, rates) == reason
    assert ap.rejected[reason] == 1
    assert ap.offboard_setpoint == before_sp and ap.accepted_setpoints == before_n


def test_body_rate_feed_forward_becomes_euler_rates():
    ap = make()
    assert ap.offer_attitude_setpoint(level_q(math.pi / 2), 0.4, (0.1, 0.0, 0.0)) is None
    ff = ap.setpoints.target.rate_ff_radps
    # FRD roll rate 0.1 at level attitude = phi_dot 0.1 (roll is shared by FRD and FLU)
    np.testing.assert_allclose(ff, (0.0, 0.0, 0.1), atol=1e-12)
    assert ap.offer_attitude_setpoint(level_q(math.pi / 2), 0.4, (0.0, 0.0, 0.2)) is None
    np.testing.assert_allclose(ap.setpoints.target.rate_ff_radps, (0.0, -0.2, 0.0), atol=1e-12)  # yaw: z down vs up


def test_param_int32_is_bytewise_and_float_round_trips():
    for v in (0, 1, 4, 7, -3, 2**31 - 1):
        wire = encode_param_value(v, PARAM_TYPE_INT32)
        assert decode_param_value(wire, PARAM_TYPE_INT32) == v
    assert encode_param_value(4, PARAM_TYPE_INT32) != 4.0  # really bytewise, not a cast
    assert decode_param_value(encode_param_value(0.7, PARAM_TYPE_REAL32), PARAM_TYPE_REAL32) == \
        pytest.approx(0.7, rel=1e-7)


def test_param_table_hover_thrust_derived_and_writes_validated():
    ap = make()
    assert ap.params["MPC_THR_HOVER"] == pytest.approx(1.0 / 2.5)
    assert ap.params.set("MPC_THR_HOVER", 0.5) is not None  # read-only, derived
    assert ap.params.set("VEH_MASS", 2.0) is not None
    assert ap.params.set("COM_OF_LOSS_T", -1.0) is not None
    assert ap.params.set("COM_OF_LOSS_T", math.nan) is not None
    assert ap.params.set("COM_OBL_RC_ACT", 4.5) is not None
    assert ap.params.set("COM_OBL_RC_ACT", 9) is not None
    assert ap.params.set("NO_SUCH", 1) is not None
    assert ap.params.set("COM_OF_LOSS_T", 0.5) is None and ap.params["COM_OF_LOSS_T"] == 0.5
    assert ap.params["MAV_SYS_ID"] == 2


def test_config_rejects_non_integer_rate_ratio():
    with pytest.raises(ValueError):
        make_cfg = AutopilotConfig(params=PARAMS, initial=VehicleState(), gains=AttitudeGains(),
                                   diff=DifferentiatorParams(), inner_rate_hz=1000.0,
                                   outer_rate_hz=300.0, thrust_full_scale_n=T_MAX)
        del make_cfg


def test_geodetic_round_trip_and_scale():
    from agents.frames import enu_from_geodetic, geodetic_from_enu
    o = (47.397742, 8.545594, 488.0)
    for p in ([0.0, 0.0, 0.0], [123.4, -56.7, 8.9], [-1000.0, 2000.0, -5.0]):
        lat, lon, alt = geodetic_from_enu(p, *o)
        np.testing.assert_allclose(enu_from_geodetic(lat, lon, alt, *o), p, atol=1e-9)
    lat, lon, _ = geodetic_from_enu([0.0, 111.32, 0.0], *o)  # ~0.001 deg of latitude per 111 m
    assert lat - o[0] == pytest.approx(1e-3, rel=1e-3) and lon == o[1]
