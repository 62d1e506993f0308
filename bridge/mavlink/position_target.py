"""SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT as PX4 reads them
(src/modules/mavlink/mavlink_receiver.cpp, handle_message_set_position_target_local_ned /
_global_int): the type_mask, the frame, and the checks, giving the ENU setpoint the position
controller flies (sim/position_control.py), or why it is refused.

Pure: the vehicle's state the relative frames need is given. The type_mask (POSITION_TARGET_
TYPEMASK): a set bit ignores that field; the position, velocity and acceleration each per axis
(LOCAL_NED, as PX4), yaw and yaw rate. Refused (the reason names the field; the node counts it):
- a used field that is not finite (an ignored field may be anything, e.g. MAVSDK's NaN);
- an unknown frame (local: LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED; global:
  GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT; GLOBAL_TERRAIN_ALT_INT needs a terrain estimate, which
  this vehicle has not: refused, as PX4 without a distance sensor drops it);
- FORCE_SET with an acceleration ("force not supported", as PX4);
- nothing to fly (PX4: "SET_POSITION_TARGET_LOCAL_NED invalid");
- an axis without any setpoint, or x and y not in pairs (PX4's PositionControl::_inputValid:
  sim/position_control.py's ``PositionSetpoint.refusal``, checked by the core).
Frames: LOCAL_NED as is; LOCAL_OFFSET_NED: the position is an offset from the current one;
BODY_NED: velocity and acceleration in the body frame (FRD, rotated by the attitude, as PX4),
the position as LOCAL_NED (MAVLink's definition; PX4 v1.14 drops it); BODY_OFFSET_NED:
velocity and acceleration as BODY_NED, the position an offset as LOCAL_OFFSET_NED. The yaw is
always NED. Global: the position (all three axes or none, as PX4) from lat/lon/alt through the
vehicle's local origin; the velocity and acceleration NED.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from agents.frames import (enu_from_geodetic, ned_from_enu_xyz, rotation_from_euler, rotation_ned_frd_from_enu_flu,
                           wrap_pi)
from sim.position_control import PositionSetpoint

M = mavlink
IGNORE_X, IGNORE_Y, IGNORE_Z = M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_Z_IGNORE
IGNORE_VX, IGNORE_VY, IGNORE_VZ = M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
IGNORE_AX, IGNORE_AY, IGNORE_AZ = M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
FORCE_SET = M.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_YAW, IGNORE_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE, M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
IGNORE_POSITION = IGNORE_X | IGNORE_Y | IGNORE_Z
IGNORE_VELOCITY = IGNORE_VX | IGNORE_VY | IGNORE_VZ
IGNORE_ACCELERATION = IGNORE_AX | IGNORE_AY | IGNORE_AZ
LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED: "LOCAL_NED", M.MAV_FRAME_LOCAL_OFFSET_NED: "LOCAL_OFFSET_NED",
                M.MAV_FRAME_BODY_NED: "BODY_NED", M.MAV_FRAME_BODY_OFFSET_NED: "BODY_OFFSET_NED"}
GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL_INT: "GLOBAL_INT", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "GLOBAL_RELATIVE_ALT_INT"}
DEG_E7 = 1e7
NAN = math.nan
PREFIX = "position target: "


@dataclass(frozen=True)
class VehicleNow:
    """What the relative frames need (the reported state): position (m) ENU, R (FRD -> NED) of
    the attitude, the swarm frame's geodetic origin (lat deg, lon deg, alt m AMSL), home's ENU up
    (m), and where this vehicle's local frame has its origin in the swarm frame (ENU, m: a
    LOCAL_NED position is relative to it, as PX4's are to the EKF origin)."""

    p_enu_m: tuple[float, float, float]
    r_ned_frd: np.ndarray
    origin: tuple[float, float, float]
    home_up_m: float
    local_origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def vehicle_now(p_enu_m, att_rad, origin: tuple[float, float, float], home_up_m: float,
                local_origin_enu_m=(0.0, 0.0, 0.0)) -> VehicleNow:
    """The VehicleNow of a reported state (paper frames: ENU position, the (theta, psi, phi) triple)."""
    return VehicleNow(tuple(float(c) for c in p_enu_m), rotation_ned_frd_from_enu_flu(rotation_from_euler(att_rad)),
                      origin, float(home_up_m), tuple(float(c) for c in local_origin_enu_m))


def parse_position_target(m, now: VehicleNow) -> PositionSetpoint | str:
    """Either message's setpoint (by its type), or why it is refused."""
    if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
        return global_int_setpoint(m, now)
    return local_ned_setpoint(m, now)


def _level(mask: int, bits, values) -> tuple[float, float, float] | str:
    """One level (position, velocity, acceleration): NaN where ignored; a used non-finite
    value refused naming its field."""
    out = []
    for bit, (name, v) in zip(bits, values):
        if mask & bit:
            out.append(NAN)
            continue
        v = float(v)
        if not math.isfinite(v):
            return f"{PREFIX}non-finite {name}"
        out.append(v)
    return tuple(out)


def _common(mask: int, m, vel_names, acc_names):
    """(vel NED, acc NED, yaw, yaw rate) or a refusal: the fields both messages share."""
    vel = _level(mask, (IGNORE_VX, IGNORE_VY, IGNORE_VZ), [(n, getattr(m, n)) for n in vel_names])
    if isinstance(vel, str):
        return vel
    acc = _level(mask, (IGNORE_AX, IGNORE_AY, IGNORE_AZ), [(n, getattr(m, n)) for n in acc_names])
    if isinstance(acc, str):
        return acc
    if any(math.isfinite(a) for a in acc) and mask & FORCE_SET:
        return f"{PREFIX}force setpoint unsupported"
    yaw = _level(mask, (IGNORE_YAW, IGNORE_YAW_RATE), [("yaw", m.yaw), ("yaw_rate", m.yaw_rate)])
    if isinstance(yaw, str):
        return yaw
    return vel, acc, yaw[0], yaw[1]


def _setpoint(p_ned, v_ned, a_ned, yaw_ned, yaw_rate_ned) -> PositionSetpoint | str:
    if not any(math.isfinite(c) for c in (*p_ned, *v_ned, *a_ned)):
        return f"{PREFIX}nothing to fly (position, velocity and acceleration ignored)"
    return PositionSetpoint(p_enu_m=ned_from_enu_xyz(*p_ned), v_enu_mps=ned_from_enu_xyz(*v_ned),
                            a_enu_mps2=ned_from_enu_xyz(*a_ned),
                            yaw_rad=wrap_pi(math.pi / 2.0 - yaw_ned) if math.isfinite(yaw_ned) else NAN,
                            yaw_rate_radps=-yaw_rate_ned if math.isfinite(yaw_rate_ned) else NAN)


def _rotate(r: np.ndarray, v) -> tuple[float, float, float]:
    """R v with the ignored (NaN) components as 0, as PX4 rotates a body setpoint; all NaN if all are."""
    if not any(math.isfinite(c) for c in v):
        return (NAN, NAN, NAN)
    out = r @ np.array([c if math.isfinite(c) else 0.0 for c in v])
    return float(out[0]), float(out[1]), float(out[2])


def local_ned_setpoint(m, now: VehicleNow) -> PositionSetpoint | str:
    """The ENU setpoint of a SET_POSITION_TARGET_LOCAL_NED, or why it is refused."""
    frame, mask = int(m.coordinate_frame), int(m.type_mask)
    if frame not in LOCAL_FRAMES:
        return f"{PREFIX}unknown frame"
    pos = _level(mask, (IGNORE_X, IGNORE_Y, IGNORE_Z), [("x", m.x), ("y", m.y), ("z", m.z)])
    if isinstance(pos, str):
        return pos
    common = _common(mask, m, ("vx", "vy", "vz"), ("afx", "afy", "afz"))
    if isinstance(common, str):
        return common
    vel, acc, yaw, yaw_rate = common
    if frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        here = ned_from_enu_xyz(*now.p_enu_m)
        pos = tuple(here[i] + pos[i] for i in range(3))
    else:  # relative to the vehicle's local origin: into the swarm frame the core flies in
        o = ned_from_enu_xyz(*now.local_origin_enu_m)
        pos = tuple(o[i] + pos[i] for i in range(3))
    if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        vel, acc = _rotate(now.r_ned_frd, vel), _rotate(now.r_ned_frd, acc)
    return _setpoint(pos, vel, acc, yaw, yaw_rate)


def global_int_setpoint(m, now: VehicleNow) -> PositionSetpoint | str:
    """The ENU setpoint of a SET_POSITION_TARGET_GLOBAL_INT, or why it is refused."""
    frame, mask = int(m.coordinate_frame), int(m.type_mask)
    if frame == M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT:
        return f"{PREFIX}terrain altitude unavailable"
    if frame not in GLOBAL_FRAMES:
        return f"{PREFIX}unknown frame"
    pos = (NAN, NAN, NAN)
    if not mask & IGNORE_POSITION:  # PX4: all three or none
        lat, lon, alt = int(m.lat_int) / DEG_E7, int(m.lon_int) / DEG_E7, float(m.alt)
        if not math.isfinite(alt):
            return f"{PREFIX}non-finite alt"
        lat0, lon0, alt0 = now.origin
        e, n, u = enu_from_geodetic(lat, lon, alt, lat0, lon0, alt0).tolist()
        if frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
            u = now.home_up_m + alt
        pos = ned_from_enu_xyz(e, n, u)
    common = _common(mask, m, ("vx", "vy", "vz"), ("afx", "afy", "afz"))
    if isinstance(common, str):
        return common
    vel, acc, yaw, yaw_rate = common
    return _setpoint(pos, vel, acc, yaw, yaw_rate)


def echo_fields(sp: PositionSetpoint, local_origin_enu_m=(0.0, 0.0, 0.0)) -> tuple[int, tuple[float, ...]]:
    """(type_mask, (x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate)) NED of a setpoint, as
    POSITION_TARGET_LOCAL_NED carries it (the position in the vehicle's local frame, whose origin
    is ``local_origin_enu_m`` in the swarm's): each field not commanded 0 with its ignore bit set."""
    p_local_enu = tuple(sp.p_enu_m[i] - local_origin_enu_m[i] for i in range(3))
    values = (*ned_from_enu_xyz(*p_local_enu), *ned_from_enu_xyz(*sp.v_enu_mps), *ned_from_enu_xyz(*sp.a_enu_mps2),
              wrap_pi(math.pi / 2.0 - sp.yaw_rad) if math.isfinite(sp.yaw_rad) else NAN,
              -sp.yaw_rate_radps if math.isfinite(sp.yaw_rate_radps) else NAN)
    bits = (IGNORE_X, IGNORE_Y, IGNORE_Z, IGNORE_VX, IGNORE_VY, IGNORE_VZ, IGNORE_AX, IGNORE_AY, IGNORE_AZ,
            IGNORE_YAW, IGNORE_YAW_RATE)
    mask = 0
    out = []
    for bit, v in zip(bits, values):
        if math.isfinite(v):
            out.append(float(v))
        else:
            mask |= bit
            out.append(0.0)
    return mask, tuple(out)
