"""bridge/mavlink/position_target.py: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT read as PX4
reads them (type_mask, frames), the refusals by reason, and the POSITION_TARGET_* echo."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as M

from agents.frames import geodetic_from_enu
from bridge.mavlink.position_target import (IGNORE_ACCELERATION, IGNORE_POSITION, IGNORE_VELOCITY, IGNORE_YAW,
                                            IGNORE_YAW_RATE, echo_fields, parse_position_target, vehicle_now)

NAN = math.nan
ORIGIN = (47.397742, 8.545594, 488.0)
# at ENU (1, 2, 10), yawed to face north (psi = pi/2: NED yaw 0), level
NOW = vehicle_now((1.0, 2.0, 10.0), (0.0, math.pi / 2, 0.0), ORIGIN, 4.0)
POSITION_ONLY = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE
VELOCITY_ONLY = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW_RATE


def local(frame=M.MAV_FRAME_LOCAL_NED, mask=POSITION_ONLY, p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0),
          a=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *p, *v, *a, yaw, yaw_rate)


def test_local_ned_position_becomes_enu_and_the_yaw_paper_psi():
    sp = parse_position_target(local(p=(5.0, 1.0, -3.0), yaw=0.0), NOW)
    assert sp.p_enu_m == (1.0, 5.0, 3.0) and all(math.isnan(c) for c in sp.v_enu_mps + sp.a_enu_mps2)
    assert sp.yaw_rad == pytest.approx(math.pi / 2) and math.isnan(sp.yaw_rate_radps)


def test_per_axis_masks_as_px4_local_ned():
    mask = M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE \
        | IGNORE_ACCELERATION | IGNORE_YAW | IGNORE_YAW_RATE
    sp = parse_position_target(local(mask=mask, p=(1.0, 2.0, NAN), v=(NAN, NAN, -0.5)), NOW)
    assert sp.p_enu_m[:2] == (2.0, 1.0) and math.isnan(sp.p_enu_m[2]) and sp.v_enu_mps[2] == 0.5
    assert math.isnan(sp.yaw_rad)


def test_offset_and_body_frames():
    sp = parse_position_target(local(M.MAV_FRAME_LOCAL_OFFSET_NED, p=(1.0, 0.0, -1.0)), NOW)
    assert sp.p_enu_m == pytest.approx((1.0, 3.0, 11.0))  # 1 m north, 1 m up of ENU (1, 2, 10)
    now_east = vehicle_now((1.0, 2.0, 10.0), (0.0, 0.0, 0.0), ORIGIN, 4.0)  # facing east
    sp = parse_position_target(local(M.MAV_FRAME_BODY_NED, VELOCITY_ONLY, v=(1.0, 0.0, 0.0)), now_east)
    assert sp.v_enu_mps == pytest.approx((1.0, 0.0, 0.0))  # forward = east
    sp = parse_position_target(local(M.MAV_FRAME_BODY_OFFSET_NED, POSITION_ONLY, p=(0.0, 2.0, 0.0)), now_east)
    assert sp.p_enu_m == pytest.approx((3.0, 2.0, 10.0))  # an offset: 2 m east of here


def test_global_int_frames_through_the_origin_and_home():
    lat, lon, _ = geodetic_from_enu((3.0, 4.0, 0.0), *ORIGIN)
    def glob(frame, alt):
        return M.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, POSITION_ONLY, int(round(lat * 1e7)),
                                                                int(round(lon * 1e7)), alt, 0, 0, 0, 0, 0, 0, 0.0, 0.0)
    sp = parse_position_target(glob(M.MAV_FRAME_GLOBAL_INT, ORIGIN[2] + 7.0), NOW)
    assert sp.p_enu_m == pytest.approx((3.0, 4.0, 7.0), abs=0.02)
    sp = parse_position_target(glob(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 7.0), NOW)
    assert sp.p_enu_m[2] == pytest.approx(4.0 + 7.0)  # above home
    assert parse_position_target(glob(M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 7.0), NOW) == \
        "position target: terrain altitude unavailable"
    assert parse_position_target(glob(M.MAV_FRAME_LOCAL_NED, 7.0), NOW) == "position target: unknown frame"


@pytest.mark.parametrize("msg, says", [
    (local(p=(NAN, 0.0, 0.0)), "position target: non-finite x"),
    (local(M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, v=(0.0, math.inf, 0.0)), "position target: non-finite vy"),
    (local(mask=POSITION_ONLY & ~IGNORE_YAW_RATE, yaw_rate=NAN), "position target: non-finite yaw_rate"),
    (local(frame=M.MAV_FRAME_GLOBAL), "position target: unknown frame"),
    (local(frame=99), "position target: unknown frame"),
    (local(mask=IGNORE_POSITION | IGNORE_VELOCITY | M.POSITION_TARGET_TYPEMASK_FORCE_SET),
     "position target: force setpoint unsupported"),
    (local(mask=IGNORE_POSITION | IGNORE_VELOCITY | IGNORE_ACCELERATION),
     "position target: nothing to fly (position, velocity and acceleration ignored)")])
def test_refused_with_a_reason_naming_the_field(msg, says):
    assert parse_position_target(msg, NOW) == says


def test_ignored_fields_may_be_nan():
    sp = parse_position_target(local(mask=VELOCITY_ONLY, p=(NAN, NAN, NAN), v=(1.0, 0.0, 0.0), a=(NAN,) * 3), NOW)
    assert sp.v_enu_mps == (0.0, 1.0, -0.0)


def test_echo_is_ned_with_ignore_bits_where_not_commanded():
    sp = parse_position_target(local(mask=POSITION_ONLY, p=(5.0, 1.0, -3.0), yaw=0.5), NOW)
    mask, f = echo_fields(sp)
    assert mask == POSITION_ONLY and f[:3] == (5.0, 1.0, -3.0) and f[9] == pytest.approx(0.5)
    assert f[3:9] == (0.0,) * 6


def test_a_local_ned_position_is_relative_to_the_vehicles_own_origin_and_echoed_in_it():
    """PX4: LOCAL_NED positions are in the vehicle's local frame (its EKF origin). A vehicle whose
    local origin is at swarm ENU (10, -4, 2) flies local NED (5, 1, -3) at swarm ENU (11, 1, 5);
    an offset frame is relative to where it is, whatever the origin; the echo is local again."""
    now = vehicle_now((1.0, 2.0, 10.0), (0.0, math.pi / 2, 0.0), ORIGIN, 4.0, (10.0, -4.0, 2.0))
    sp = parse_position_target(local(p=(5.0, 1.0, -3.0)), now)
    assert sp.p_enu_m == (11.0, 1.0, 5.0)
    offset = parse_position_target(local(frame=M.MAV_FRAME_LOCAL_OFFSET_NED, p=(1.0, 0.0, 0.0)), now)
    assert offset.p_enu_m == (1.0, 3.0, 10.0)  # 1 m north of where it is
    _, f = echo_fields(sp, (10.0, -4.0, 2.0))
    assert f[:3] == (5.0, 1.0, -3.0)
