"""What the agent makes of its autopilot's telemetry: the vehicle's state in the paper's frames
(``Telemetry``), from a LOCAL_POSITION_NED and an ATTITUDE_QUATERNION paired by their stamp, and
the checks that tell a vehicle's state from garbage. LOCAL_POSITION_NED is in the autopilot's
own local frame (PX4's EKF origin); ``telemetry_of`` maps it into the swarm's frame through where
that origin sits in it (``origin_enu_m``, from GPS_GLOBAL_ORIGIN: bridge/mavlink/offboard.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from agents.frames import euler_from_quaternion_ned_frd_xyz, ned_from_enu_xyz, swarm_from_local_xyz

# The largest telemetry values accepted (m, m/s): beyond them a packet is garbage, not a vehicle.
POSITION_MAX_M = 1e7
VELOCITY_MAX_MPS = 1e4
QUATERNION_ZERO_NORM = 1e-6  # shorter: a zero quaternion
QUATERNION_NORM_TOLERANCE = 1e-2  # |norm - 1| allowed of a reported attitude (float32 on the wire)
POSITIONS_KEPT = 8  # positions kept by stamp for their attitude to pair with


@dataclass(frozen=True)
class Telemetry:
    """One snapshot in the paper's frames, stamped with the autopilot's sim time."""

    time_boot_ms: int
    p_enu_m: tuple[float, float, float]
    v_enu_mps: tuple[float, float, float]
    att_rad: tuple[float, float, float]  # (theta, psi, phi), theta in [-pi/2, pi/2]


def telemetry_problem(pos, att) -> str | None:
    """Why a LOCAL_POSITION_NED + ATTITUDE_QUATERNION pair cannot be a vehicle's state (None if
    it can): non-finite or absurd values, a quaternion far from unit length."""
    values = (pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz, att.q1, att.q2, att.q3, att.q4)
    if not all(math.isfinite(v) for v in values):
        return "non-finite telemetry"
    if max(abs(pos.x), abs(pos.y), abs(pos.z)) > POSITION_MAX_M:
        return "position out of range"
    if max(abs(pos.vx), abs(pos.vy), abs(pos.vz)) > VELOCITY_MAX_MPS:
        return "velocity out of range"
    norm = math.sqrt(att.q1 ** 2 + att.q2 ** 2 + att.q3 ** 2 + att.q4 ** 2)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return "zero quaternion" if norm < QUATERNION_ZERO_NORM else "non-unit quaternion"
    return None


SWARM_ORIGIN_ENU_M = (0.0, 0.0, 0.0)  # a local origin at the swarm's: the numbers pass unchanged


def telemetry_of(pos, att, origin_enu_m=SWARM_ORIGIN_ENU_M) -> Telemetry:
    """The state of a LOCAL_POSITION_NED and an ATTITUDE_QUATERNION (NED/FRD) in the paper's
    frames, stamped with the attitude's time_boot_ms; the position moved from the autopilot's
    local frame into the swarm's by ``origin_enu_m`` (where the local origin sits in the swarm's
    ENU frame: (0, 0, 0) adds exact zeros, so the float32 values pass unchanged)."""
    p = swarm_from_local_xyz(*ned_from_enu_xyz(pos.x, pos.y, pos.z), origin_enu_m)  # ENU from NED: the same swap
    v = ned_from_enu_xyz(pos.vx, pos.vy, pos.vz)
    return Telemetry(att.time_boot_ms, p, v, euler_from_quaternion_ned_frd_xyz((att.q1, att.q2, att.q3, att.q4)))


class PositionsByStamp:
    """The last few LOCAL_POSITION_NED, by time_boot_ms, for an ATTITUDE_QUATERNION to pair with.

    exact: pair only with the position of the same stamp (lockstep: a lost position must not
    pair the step's attitude with the last step's position); else with the latest position
    when none has the attitude's stamp (real time: the streams need not be aligned).
    """

    def __init__(self, exact: bool) -> None:
        self.exact = exact
        self.latest = None
        self._by_stamp: dict[int, object] = {}

    def add(self, pos) -> None:
        self.latest = pos
        self._by_stamp[pos.time_boot_ms] = pos
        if len(self._by_stamp) > POSITIONS_KEPT:
            self._by_stamp.pop(next(iter(self._by_stamp)))

    def for_stamp(self, time_boot_ms: int):
        """The position an attitude of this stamp pairs with, or None."""
        if self.latest is None:
            return None
        return self._by_stamp.get(time_boot_ms, None if self.exact else self.latest)
