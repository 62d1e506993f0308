"""Desired thrust and attitude (34) from the position command u, and the actuator profiles.

(34) with a free yaw psi_d, in the thrust-vector form (docs/design/departures.md): the thrust axis
must be parallel to u, since (18) says u = (T/m) R_B->I e_z. With w = Rz(-psi_d) u:

    T_d     = m |u|
    phi_d   = arcsin(-w_y / |u|)          (= the paper's arcsin(m (u_x s_psi - u_y c_psi) / T))
    theta_d = atan2(w_x, w_z)             (= the paper's arctan(w_x / u_z) when u_z > 0)

atan2 makes it defined for every u: when u_z <= 0 the ideal profile asks for a pitch past
90 degrees (thrust pointing down, the only way an unconstrained law can pull down faster
than gravity); at u = 0 the thrust is zero and the attitude level. The realistic profile
never gets there: its floor on vertical thrust keeps u_z > 0.

Profiles (docs/design/departures.md): ``ideal`` has no limits and reproduces the paper; ``realistic``
bounds thrust to [0, T_max] (T_max = 2.5 m g by default), tilt to 35 degrees, and keeps the
vertical thrust at least a fraction of the weight, prioritising the vertical component
(as PX4's thrust-vector limiting does): first clamp u_z, then shrink the horizontal part.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.jit import kernel


@dataclass(frozen=True)
class ActuatorProfile:
    name: str
    thrust_to_weight_max: float = math.inf  # T_max / (m g)
    tilt_max_rad: float = math.pi  # max angle between thrust axis and vertical
    vertical_thrust_min_ratio: float = -math.inf  # floor on T cos(tilt) / (m g)

    def __post_init__(self) -> None:
        if not self.thrust_to_weight_max > 1.0:
            raise ValueError(f"profile {self.name}: thrust_to_weight_max must exceed 1, "
                             f"got {self.thrust_to_weight_max}")
        if not 0.0 < self.tilt_max_rad <= math.pi:
            raise ValueError(f"profile {self.name}: tilt_max_deg must be in (0, 180], got "
                             f"{math.degrees(self.tilt_max_rad)}")
        if self.vertical_thrust_min_ratio >= 1.0:
            raise ValueError(f"profile {self.name}: vertical_thrust_min_ratio must be below 1, "
                             f"got {self.vertical_thrust_min_ratio}")

    @property
    def limited(self) -> bool:
        return (math.isfinite(self.thrust_to_weight_max) or self.tilt_max_rad < math.pi
                or math.isfinite(self.vertical_thrust_min_ratio))

    def thrust_max_n(self, mass_kg: float, gravity_mps2: float) -> float:
        return self.thrust_to_weight_max * mass_kg * gravity_mps2


IDEAL = ActuatorProfile("ideal")
REALISTIC = ActuatorProfile("realistic", thrust_to_weight_max=2.5, tilt_max_rad=math.radians(35.0),
                            vertical_thrust_min_ratio=0.1)


def limit_constants(profile: ActuatorProfile, gravity_mps2: float) -> tuple[float, float, float, bool]:
    """What ``limit_command_xyz`` needs of a profile: (a_max, a_z_min in m/s^2, tan of the
    tilt limit (inf at 90 degrees and beyond), limited)."""
    a_max = profile.thrust_to_weight_max * gravity_mps2
    a_z_min = max(profile.vertical_thrust_min_ratio * gravity_mps2, 0.0)
    tan_tilt = math.tan(profile.tilt_max_rad) if profile.tilt_max_rad < math.pi / 2 else math.inf
    return a_max, a_z_min, tan_tilt, profile.limited


def limit_command(u_mps2: np.ndarray, profile: ActuatorProfile, gravity_mps2: float) -> tuple[np.ndarray, bool]:
    """Apply the profile's limits to the acceleration command; returns (u_limited, saturated)."""
    if not profile.limited:
        return u_mps2, False
    ux, uy, uz = (float(c) for c in u_mps2)
    ux, uy, uz, saturated = limit_command_xyz(ux, uy, uz, *limit_constants(profile, gravity_mps2))
    return np.array([ux, uy, uz]), saturated


@kernel
def limit_command_xyz(ux: float, uy: float, uz: float, a_max: float, a_z_min: float, tan_tilt: float,
                      limited: bool) -> tuple[float, float, float, bool]:
    """``limit_command`` compiled, with the profile as ``limit_constants``: (u_x, u_y, u_z,
    saturated), the command itself if unlimited."""
    if not limited:
        return ux, uy, uz, False
    az = min(max(uz, a_z_min), a_max)
    h = math.hypot(ux, uy)
    h_max = az * tan_tilt if tan_tilt < math.inf else math.inf
    if math.isfinite(a_max):
        h_max = min(h_max, math.sqrt(max(a_max * a_max - az * az, 0.0)))
    scale = h_max / h if h > h_max else 1.0
    return ux * scale, uy * scale, az, (az != uz or scale != 1.0)


def desired_thrust_attitude(u_mps2: np.ndarray, yaw_d_rad: float, mass_kg: float,
                            yaw_rad: float | None = None) -> tuple[float, np.ndarray]:
    """(34): (T_d in N, (theta_d, psi_d, phi_d) in rad) for the acceleration command u.

    yaw_rad: the vehicle's current yaw. (34) resolves u in the frame of psi_d, which puts
    the thrust where u asks only once psi = psi_d. Section IV starts the followers up to
    150 degrees away from psi_d = 0 (Table 3), and with (34) as printed the horizontal
    thrust points the wrong way for the seconds the yaw takes to settle, and the cascade
    diverges. Given the current yaw, theta_d and phi_d tilt the thrust along u for the yaw
    the vehicle has, while psi_d is still the yaw it is steered to. None: (34) as printed.
    """
    ux, uy, uz = (float(c) for c in u_mps2)
    frame_yaw = float(yaw_d_rad) if yaw_rad is None else float(yaw_rad)
    thrust_n, theta, psi, phi = desired_thrust_attitude_xyz(ux, uy, uz, float(yaw_d_rad), float(mass_kg), frame_yaw)
    return thrust_n, np.array([theta, psi, phi])


@kernel
def desired_thrust_attitude_xyz(ux: float, uy: float, uz: float, yaw_d_rad: float, mass_kg: float,
                                frame_yaw_rad: float) -> tuple[float, float, float, float]:
    """``desired_thrust_attitude`` compiled: (T_d, theta_d, psi_d, phi_d), with u resolved in
    the frame of frame_yaw_rad (the vehicle's yaw; yaw_d_rad for (34) as printed)."""
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if norm < 1e-12:
        return 0.0, 0.0, yaw_d_rad, 0.0
    c, s = math.cos(frame_yaw_rad), math.sin(frame_yaw_rad)
    wx = ux * c + uy * s
    wy = -ux * s + uy * c
    phi = math.asin(max(-1.0, min(1.0, -wy / norm)))
    theta = math.atan2(wx, uz)
    return mass_kg * norm, theta, yaw_d_rad, phi
