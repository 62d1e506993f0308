"""The go-to law of the autopilot's auto modes: the position setpoint that flies a mission leg,
the return of AUTO.RTL and a reposition (MAV_CMD_DO_REPOSITION) to a point, and the descent of
a landing, all flown by the position controller (sim/position_control.py) as offboard position
setpoints are.

Pure (its state is stepped at the outer rate by the core). As PX4's auto modes feed the
position controller from FlightTaskAuto's trajectory generator (position, velocity and
acceleration setpoints), ``Approach`` moves a reference point horizontally towards the target:
its speed goes to the cruise speed, at most MPC_ACC_HOR of acceleration (the vector: turns
too), and slows down to stop on the target (speed at most sqrt(2 MPC_ACC_HOR d) at distance d, in
its discrete form).
The position controller flies the reference with its velocity and acceleration as
feed-forwards. Where it departs from PX4: the profile is acceleration-limited, not
jerk-limited (no MPC_JERK_AUTO), it flies straight from where the reference is to the target
(no tracking of the line from the previous waypoint), and a fly-through waypoint is turned
round at the acceleration limit once reached instead of PX4's planned corner cut. The vertical
setpoint is the target's altitude, climbed or descended at the controller's MPC_Z_VEL_MAX_UP /
_DN; a landing descends at MPC_LAND_SPEED.
"""
from __future__ import annotations

import math
from typing import Mapping

from sim.position_control import PositionSetpoint

NAN = math.nan
DEFAULT_SPEED = -1.0  # a requested speed <= 0 (MAVLink's -1): the default cruise speed
ARRIVED_M = 1e-6  # the reference this close to its target and nearly still is on it


def cruise_speed_mps(params: Mapping[str, float], requested_mps: float = DEFAULT_SPEED) -> float:
    """The horizontal speed of a leg (m/s): ``requested_mps`` if positive, else MPC_XY_CRUISE;
    at most MPC_XY_VEL_MAX (PX4 limits a changed speed to it)."""
    speed = requested_mps if requested_mps > 0.0 else params["MPC_XY_CRUISE"]
    return min(speed, params["MPC_XY_VEL_MAX"])


def horizontal_distance_m(a, b) -> float:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


def stopping_speed_mps(d_m: float, acc_mps2: float, dt_s: float) -> float:
    """The highest speed (m/s) from which braking at ``acc_mps2`` in steps of ``dt_s`` (the
    speed updated first, then the position) stops within ``d_m``: n steps of a dt each brake
    a dt^2 n (n + 1) / 2; the continuous limit is sqrt(2 a d)."""
    step = acc_mps2 * dt_s
    return step * (math.sqrt(0.25 + 2.0 * d_m / (step * dt_s)) - 0.5)


class Approach:
    """The horizontal reference point (m, ENU) and its velocity (m/s) the auto modes fly."""

    def __init__(self) -> None:
        self.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def reset(self, p_enu_m, v_enu_mps) -> None:
        """Start from the vehicle: its position and horizontal velocity (an auto mode is entered)."""
        self.r_m = [float(p_enu_m[0]), float(p_enu_m[1])]
        self.v_mps = [float(v_enu_mps[0]), float(v_enu_mps[1])]

    def setpoint(self, target_enu_m, speed_mps: float, acc_mps2: float, dt_s: float, yaw_rad: float = NAN,
                 descent_mps: float | None = None) -> PositionSetpoint:
        """One outer step of ``dt_s`` towards ``target_enu_m`` (m, ENU) at ``speed_mps`` and at most
        ``acc_mps2`` (MPC_ACC_HOR): the setpoint at the target's altitude, or descending at
        ``descent_mps`` (a landing); yaw_rad: the paper's psi (NaN: held)."""
        (rx, ry), (vx, vy) = self.r_m, self.v_mps
        dx, dy = float(target_enu_m[0]) - rx, float(target_enu_m[1]) - ry
        d = math.hypot(dx, dy)
        want = min(speed_mps, stopping_speed_mps(d, acc_mps2, dt_s), d / dt_s) if d > 0.0 else 0.0
        wx, wy = (dx / d * want, dy / d * want) if d > 0.0 else (0.0, 0.0)
        ax, ay = (wx - vx) / dt_s, (wy - vy) / dt_s
        a = math.hypot(ax, ay)
        if a > acc_mps2:
            ax, ay = ax * acc_mps2 / a, ay * acc_mps2 / a
        vx, vy = vx + ax * dt_s, vy + ay * dt_s
        rx, ry = rx + vx * dt_s, ry + vy * dt_s
        passed = d > 0.0 and (float(target_enu_m[0]) - rx) * dx + (float(target_enu_m[1]) - ry) * dy < 0.0
        if (d <= ARRIVED_M or passed) and math.hypot(vx, vy) <= acc_mps2 * dt_s:  # on it, or just past it
            (rx, ry), (vx, vy), (ax, ay) = (float(target_enu_m[0]), float(target_enu_m[1])), (0.0, 0.0), (0.0, 0.0)
        self.r_m, self.v_mps = [rx, ry], [vx, vy]
        if descent_mps is None:
            return PositionSetpoint(p_enu_m=(rx, ry, float(target_enu_m[2])), v_enu_mps=(vx, vy, NAN),
                                    a_enu_mps2=(ax, ay, NAN), yaw_rad=yaw_rad)
        return PositionSetpoint(p_enu_m=(rx, ry, NAN), v_enu_mps=(vx, vy, -descent_mps),
                                a_enu_mps2=(ax, ay, NAN), yaw_rad=yaw_rad)


def land_setpoint(x_enu_m: float, y_enu_m: float, land_speed_mps: float, yaw_rad: float = NAN) -> PositionSetpoint:
    """A landing's setpoint: hold x, y (m, ENU) and descend at ``land_speed_mps`` (MPC_LAND_SPEED),
    as AUTO.LAND does (sim/hold_land.py)."""
    return PositionSetpoint(p_enu_m=(float(x_enu_m), float(y_enu_m), NAN), v_enu_mps=(NAN, NAN, -land_speed_mps),
                            yaw_rad=yaw_rad)


def yaw_of_heading_deg(heading_deg: float) -> float:
    """The paper's psi (ENU yaw from east, rad) of a MAVLink mission item's yaw (param4: heading
    in degrees from north, clockwise); NaN stays NaN (keep the yaw)."""
    if math.isnan(heading_deg):
        return NAN
    return math.remainder(math.pi / 2.0 - math.radians(heading_deg), 2.0 * math.pi)
