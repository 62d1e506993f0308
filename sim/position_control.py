"""A PX4-like multicopter position controller: position P -> velocity PID -> acceleration ->
thrust vector -> attitude and thrust (34), what the autopilot flies an offboard position,
velocity or acceleration setpoint with.

Pure: no clocks; dt is given. It is PX4's PositionControl (src/modules/mc_pos_control/
PositionControl/PositionControl.cpp, v1.14) written in ENU (z up) instead of NED:
- ``_positionControl``: v_sp = v_ff + MPC_XY_P / MPC_Z_P * (p_sp - p) (an axis without a
  velocity feed-forward takes the P term alone), the horizontal speed limited to MPC_XY_VEL_MAX
  (the norm of the sum: PX4's constrainXY keeps the P part first), the vertical to
  [-MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP].
- ``_velocityControl``: a_sp = a_ff + P (v_sp - v) + I - D dv/dt (MPC_*_VEL_P/I/D_ACC, in
  m/s^2 per m/s), the vertical integral within +-g; anti-windup as PX4: the vertical error is
  dropped while the thrust is at MPC_THR_MIN / MPC_THR_MAX in its direction, the horizontal one
  by tracking (gain 2 / MPC_XY_VEL_P_ACC) of what the thrust limit let through.
- ``_accelerationControl`` (MPC_ACC_DECOUPLE = 1, PX4's default): the thrust direction from
  (a_x, a_y, g), tilted at most MPC_TILTMAX_AIR; the collective so that hover thrust
  MPC_THR_HOVER gives g vertically, at least MPC_THR_MIN; then vertical priority with PX4's
  horizontal margin (MPC_THR_XY_MARG) and the norm at most MPC_THR_MAX.
The thrust vector (normalized, ENU) becomes the inner loop's target by (34)
(agents/thrust_attitude.py's thrust-vector form) at the setpoint's yaw.

dv/dt (PX4: the estimator's acceleration) is the difference of the measured velocity over
one call. The horizontal speed limit of the sum and the yaw law (a yaw setpoint, else a yaw
rate integrated, else the yaw held) are this module's simplifications.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from agents.frames import wrap_pi
from agents.thrust_attitude import desired_thrust_attitude_xyz

NAN = math.nan
THR_XY_MARGIN = 0.3  # PX4's MPC_THR_XY_MARG default: horizontal thrust kept under vertical priority
TILT_REJECTION_MIN = 1e-12  # |rejection|^2 below: the thrust is vertical (PX4: FLT_EPSILON)
ZERO_THRUST_NORM = 1e-12


def _fin(v: float) -> bool:
    return math.isfinite(v)


@dataclass(frozen=True)
class PositionSetpoint:
    """PX4's trajectory_setpoint in ENU: NaN where an axis is not commanded at that level.
    yaw_rad: the paper's psi (ENU yaw, from east), NaN: none; yaw_rate_radps: its rate."""

    p_enu_m: tuple[float, float, float] = (NAN, NAN, NAN)
    v_enu_mps: tuple[float, float, float] = (NAN, NAN, NAN)
    a_enu_mps2: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yaw_rate_radps: float = NAN

    def refusal(self) -> str | None:
        """PX4's PositionControl::_inputValid: every axis commanded at some level, x and y
        commanded in pairs; None if valid."""
        levels = (self.p_enu_m, self.v_enu_mps, self.a_enu_mps2)
        for i, axis in enumerate("xyz"):
            if not any(_fin(level[i]) for level in levels):
                return f"no setpoint for axis {axis}"
        for name, level in zip(("position", "velocity", "acceleration"), levels):
            if _fin(level[0]) != _fin(level[1]):
                return f"{name} x and y not paired"
        return None


@dataclass(frozen=True)
class PositionGains:
    """PX4's MPC_* parameters (units as PX4's: m/s^2 per m/s and per m, m/s, deg, normalized)."""

    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    z_vel_d: float = 0.0
    xy_vel_max_mps: float = 12.0
    z_vel_max_up_mps: float = 3.0
    z_vel_max_dn_mps: float = 1.5
    tilt_max_deg: float = 45.0
    thr_min: float = 0.12
    thr_max: float = 1.0
    thr_hover: float = 0.5

    @classmethod
    def from_params(cls, p: Mapping[str, float]) -> "PositionGains":
        """The gains of a parameter table (sim/params.py), read at each call so a PARAM_SET acts."""
        return cls(p["MPC_XY_P"], p["MPC_Z_P"], p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_I_ACC"],
                   p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_P_ACC"], p["MPC_Z_VEL_I_ACC"], p["MPC_Z_VEL_D_ACC"],
                   p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"], p["MPC_TILTMAX_AIR"],
                   p["MPC_THR_MIN"], p["MPC_THR_MAX"], p["MPC_THR_HOVER"])


def limit_tilt(body: tuple[float, float, float], max_rad: float) -> tuple[float, float, float]:
    """PX4's ControlMath::limitTilt of a unit vector against up (0, 0, 1)."""
    bx, by, bz = body
    angle = min(math.acos(max(-1.0, min(1.0, bz))), max_rad)
    rx, ry = bx, by  # the rejection of body from up
    n2 = rx * rx + ry * ry
    if n2 < TILT_REJECTION_MIN:
        rx, ry, n2 = 1.0, 0.0, 1.0
    n = math.sqrt(n2)
    s = math.sin(angle)
    return s * rx / n, s * ry / n, math.cos(angle)


class PositionController:
    """The controller's state (the velocity integral, the last velocity, the held yaw) and its law."""

    def __init__(self, gravity_mps2: float) -> None:
        self.g = gravity_mps2
        self.reset(0.0)

    def reset(self, yaw_rad: float) -> None:
        """Clear the integral and the derivative's memory; hold yaw_rad until a yaw setpoint."""
        self.vel_int = [0.0, 0.0, 0.0]
        self._v_prev: tuple[float, float, float] | None = None
        self.yaw_ref_rad = float(yaw_rad)
        self.v_sp_enu_mps = (0.0, 0.0, 0.0)  # what the last call commanded, for telemetry and tests
        self.a_sp_enu_mps2 = (0.0, 0.0, 0.0)

    def thrust_vector(self, sp: PositionSetpoint, p, v, k: PositionGains, dt_s: float) -> tuple[float, float, float]:
        """The normalized thrust vector (ENU, up positive) for position p (m) and velocity v
        (m/s), ENU: one PX4 PositionControl update of dt_s."""
        g = self.g
        dv = (0.0, 0.0, 0.0) if self._v_prev is None or dt_s <= 0 else tuple(
            (v[i] - self._v_prev[i]) / dt_s for i in range(3))
        self._v_prev = (float(v[0]), float(v[1]), float(v[2]))
        # _positionControl
        gains_p = (k.xy_p, k.xy_p, k.z_p)
        vel_sp = list(sp.v_enu_mps)
        for i in range(3):
            vp = (sp.p_enu_m[i] - p[i]) * gains_p[i]
            if _fin(vp):
                vel_sp[i] = vel_sp[i] + vp if _fin(vel_sp[i]) else vp
        if _fin(vel_sp[0]) and _fin(vel_sp[1]):
            h = math.hypot(vel_sp[0], vel_sp[1])
            if h > k.xy_vel_max_mps:
                vel_sp[0], vel_sp[1] = vel_sp[0] * k.xy_vel_max_mps / h, vel_sp[1] * k.xy_vel_max_mps / h
        if _fin(vel_sp[2]):
            vel_sp[2] = min(max(vel_sp[2], -k.z_vel_max_dn_mps), k.z_vel_max_up_mps)
        # _velocityControl
        self.vel_int[2] = min(max(self.vel_int[2], -g), g)
        vp_, vi_, vd_ = (k.xy_vel_p, k.xy_vel_p, k.z_vel_p), (k.xy_vel_i, k.xy_vel_i, k.z_vel_i), \
            (k.xy_vel_d, k.xy_vel_d, k.z_vel_d)
        err = [vel_sp[i] - v[i] for i in range(3)]
        acc = list(sp.a_enu_mps2)
        for i in range(3):
            av = err[i] * vp_[i] + self.vel_int[i] - dv[i] * vd_[i]
            if _fin(av):
                acc[i] = acc[i] + av if _fin(acc[i]) else av
        acc = [a if _fin(a) else 0.0 for a in acc]
        thr = self._acceleration_control(acc, k)
        # Integrator anti-windup in the vertical (ENU: up thrust at its limits)
        if (thr[2] <= k.thr_min and err[2] <= 0.0) or (thr[2] >= k.thr_max and err[2] >= 0.0):
            err[2] = 0.0
        thr = self._vertical_priority(thr, k)
        # Tracking anti-windup in the horizontal
        to_acc = g / k.thr_hover
        prod = (thr[0] * to_acc, thr[1] * to_acc)
        if acc[0] ** 2 + acc[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
            arw = 2.0 / k.xy_vel_p
            err[0] -= arw * (acc[0] - prod[0])
            err[1] -= arw * (acc[1] - prod[1])
        for i in range(3):
            e = err[i] if _fin(err[i]) else 0.0
            self.vel_int[i] += e * vi_[i] * dt_s
        self.v_sp_enu_mps = tuple(vel_sp)
        self.a_sp_enu_mps2 = tuple(acc)
        return thr

    def _acceleration_control(self, acc, k: PositionGains) -> list[float]:
        """PX4's _accelerationControl (decoupled): direction from (a_x, a_y, g), tilt limited,
        collective = (a_z h / g + h) / cos(tilt), at least MPC_THR_MIN."""
        g = self.g
        n = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + g * g)
        body = limit_tilt((acc[0] / n, acc[1] / n, g / n), math.radians(k.tilt_max_deg))
        thrust_up = acc[2] * (k.thr_hover / g) + k.thr_hover
        collective = max(thrust_up / body[2], k.thr_min)
        return [body[0] * collective, body[1] * collective, body[2] * collective]

    @staticmethod
    def _vertical_priority(thr, k: PositionGains) -> list[float]:
        """PX4's saturation: vertical first, keeping MPC_THR_XY_MARG of horizontal, norm <= MPC_THR_MAX."""
        xy = math.hypot(thr[0], thr[1])
        allocated = min(xy, THR_XY_MARGIN)
        z = min(thr[2], math.sqrt(max(k.thr_max ** 2 - allocated ** 2, 0.0)))
        xy_max = math.sqrt(max(k.thr_max ** 2 - z * z, 0.0))
        sx = xy_max / xy if xy > xy_max else 1.0
        return [thr[0] * sx, thr[1] * sx, z]

    def yaw(self, sp: PositionSetpoint, dt_s: float) -> float:
        """The yaw to fly (psi, rad): the setpoint's, else its rate integrated, else held."""
        if _fin(sp.yaw_rad):
            self.yaw_ref_rad = float(sp.yaw_rad)
        elif _fin(sp.yaw_rate_radps):
            self.yaw_ref_rad = wrap_pi(self.yaw_ref_rad + sp.yaw_rate_radps * dt_s)
        return self.yaw_ref_rad


def attitude_of_thrust(thr_enu, yaw_rad: float, thrust_full_scale_n: float, mass_kg: float):
    """((theta, psi, phi) rad, thrust N) of a normalized thrust vector (ENU) at yaw psi, by (34):
    the thrust in N is |thr| * T_max, its direction the acceleration command's."""
    tx, ty, tz = (c * thrust_full_scale_n / mass_kg for c in thr_enu)
    if math.sqrt(tx * tx + ty * ty + tz * tz) < ZERO_THRUST_NORM:
        return (0.0, yaw_rad, 0.0), 0.0
    thrust_n, theta, psi, phi = desired_thrust_attitude_xyz(tx, ty, tz, yaw_rad, mass_kg, yaw_rad)
    return (theta, psi, phi), thrust_n
