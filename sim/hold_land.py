"""The hold, takeoff, landing and manual flight of the autopilot: the references that the
position controller (sim/position_control.py, the one OFFBOARD position setpoints fly on, as
PX4's flight tasks feed its PositionControl) flies when no offboard setpoint does
(``position_setpoint``), and the earlier PD law (``attitude_command``: MANUAL's level hover).

Pure. It flies by the state the autopilot reports (the truth plus its sensor errors), as a real
autopilot flies by its estimator: an acceleration command from a PD law on the position
reference taken when the mode was entered, the nominal vehicle's linear drag compensated (4),
limited in tilt and vertical thrust, then (34) in the yaw frame, as the agents do.
"""
from __future__ import annotations

import math

import numpy as np

from agents.nominal import NominalVehicle
from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz
from sim.goto import land_setpoint
from sim.modes import Mode
from sim.position_control import PositionSetpoint
from sim.vehicle import VehicleState

# Position-law gains (1/s^2 and 1/s); the attitude loop (36)-(38) settles in a fraction of a
# second, so this outer loop is an order slower.
HOLD_KP_XY, HOLD_KD_XY = 1.0, 2.0
HOLD_KP_Z, HOLD_KD_Z = 1.5, 2.5
TAKEOFF_DONE_M = 0.1  # takeoff ends this close to its altitude (m)
MIN_VERTICAL_ACCEL_G = 0.1  # the commanded vertical acceleration is at least this fraction of g


class HoldLandControl:
    """The position reference of HOLD / TAKEOFF / LAND and the law that flies it (MANUAL: no
    RC, sticks centred, level at hover thrust)."""

    def __init__(self, p_ref_enu_m, yaw_ref_rad: float) -> None:
        self.p_ref_enu_m = np.array(p_ref_enu_m, dtype=float)
        self.yaw_ref_rad = float(yaw_ref_rad)

    def enter(self, mode: Mode, s: VehicleState, takeoff_alt_m: float,
              takeoff_z_enu_m: float | None = None) -> None:
        """A mode is entered (or the vehicle armed in it) at the reported state ``s``: hold here,
        TAKEOFF: takeoff_alt_m (MIS_TAKEOFF_ALT) above here, or up to takeoff_z_enu_m (the
        altitude of MAV_CMD_NAV_TAKEOFF) if given, never down (PX4: "already higher than
        takeoff altitude": it holds)."""
        self.p_ref_enu_m = np.array(s.p_enu_m, dtype=float)
        self.yaw_ref_rad = float(s.att_rad[1])
        if mode is Mode.TAKEOFF:
            if takeoff_z_enu_m is None:
                self.p_ref_enu_m[2] = s.p_enu_m[2] + takeoff_alt_m
            else:
                self.p_ref_enu_m[2] = max(float(takeoff_z_enu_m), float(s.p_enu_m[2]))

    def position_setpoint(self, mode: Mode, land_speed_mps: float) -> PositionSetpoint | None:
        """The setpoint of HOLD / TAKEOFF (the reference position: PX4's AUTO.LOITER, and its
        takeoff climb, limited by MPC_Z_VEL_MAX_UP) and LAND (the reference's horizontal
        position, down at land_speed_mps: MPC_LAND_SPEED) at the reference yaw; None for MANUAL."""
        if mode is Mode.MANUAL:
            return None
        x, y, z = (float(c) for c in self.p_ref_enu_m)
        if mode is Mode.LAND:
            return land_setpoint(x, y, land_speed_mps, self.yaw_ref_rad)
        return PositionSetpoint(p_enu_m=(x, y, z), yaw_rad=self.yaw_ref_rad)

    def attitude_command(self, mode: Mode, px, py, pz, vx, vy, vz, model: NominalVehicle,
                         land_speed_mps: float, tilt_max_deg: float, thrust_max_n: float):
        """((theta, psi, phi) rad, thrust N) for the position (m) and velocity (m/s), ENU.

        Runs at every outer tick, so it is written in plain floats (no small numpy arrays).
        land_speed_mps: MPC_LAND_SPEED; tilt_max_deg: MPC_TILTMAX_AIR; thrust_max_n: T_max.
        """
        g, m = model.gravity_mps2, model.mass_kg
        kx, ky, kz = model.drag_per_s
        if mode is Mode.MANUAL:
            ax, ay, az = 0.0, 0.0, g
        else:
            rx, ry, rz = self.p_ref_enu_m
            ax = HOLD_KP_XY * (rx - px) - HOLD_KD_XY * vx + kx * vx
            ay = HOLD_KP_XY * (ry - py) - HOLD_KD_XY * vy + ky * vy
            if mode is Mode.LAND:
                az = HOLD_KD_Z * (-land_speed_mps - vz) + g
            else:
                az = HOLD_KP_Z * (rz - pz) - HOLD_KD_Z * vz + g
            az += kz * vz  # linear drag compensation of (4)
        # The thrust vector: vertical thrust at least MIN_VERTICAL_ACCEL_G, tilt within
        # tilt_max_deg (the realistic profile's limiting), then (34) in the yaw frame.
        ax, ay, az, _ = limit_command_xyz(ax, ay, az, math.inf, MIN_VERTICAL_ACCEL_G * g,
                                          math.tan(math.radians(tilt_max_deg)), True)
        psi = self.yaw_ref_rad
        thrust, theta, _, phi = desired_thrust_attitude_xyz(ax, ay, az, psi, m, psi)
        return (theta, psi, phi), min(thrust, thrust_max_n)

    def takeoff_reached(self, pz) -> bool:
        """The altitude pz (m, ENU) is within TAKEOFF_DONE_M of the takeoff reference."""
        return abs(self.p_ref_enu_m[2] - pz) < TAKEOFF_DONE_M
