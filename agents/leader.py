"""The leader: the reference trajectory, and the leader's outer loop.

Section IV's trajectory is [5 sin 0.2t, 5 cos 0.2t, t]: a ``Helix`` with radius 5 m,
0.2 rad/s and a 1 m/s climb. A ``virtual`` leader publishes the trajectory itself; a
``vehicle`` leader flies it on its own autopilot with the same finite-time law as (19)-(21)
(its only neighbour being the trajectory) and publishes its actual state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.messages import EstimateMessage
from agents.position import PositionGains
from agents.finite_time import sig
from agents.follower import OuterOutput, commanded_acceleration
from agents.thrust_attitude import ActuatorProfile, desired_thrust_attitude, limit_command
from sim.vehicle import VehicleParams


@dataclass(frozen=True)
class Helix:
    """p(t) = center + [r sin(w t + phase), r cos(w t + phase), climb t] (ENU, m)."""

    radius_m: float = 5.0
    rate_radps: float = 0.2
    climb_mps: float = 1.0
    phase_rad: float = 0.0
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_m, v_mps, a_mps2) at t."""
        r, w = self.radius_m, self.rate_radps
        a = w * t_s + self.phase_rad
        s, c = math.sin(a), math.cos(a)
        cx, cy, cz = self.center_m
        p = np.array([cx + r * s, cy + r * c, cz + self.climb_mps * t_s])
        v = np.array([r * w * c, -r * w * s, self.climb_mps])
        acc = np.array([-r * w * w * s, -r * w * w * c, 0.0])
        return p, v, acc


def leader_message(k: int, t_s: float, p_m, v_mps, a_mps2) -> EstimateMessage:
    """The leader's state in the shape of an estimate (see agents/messages.py)."""
    return EstimateMessage(0, k, t_s, p_m, v_mps, v_mps, a_mps2, p_m, v_mps, a_mps2)


class VirtualLeader:
    """The trajectory alone, no vehicle."""

    def __init__(self, trajectory: Helix) -> None:
        self.trajectory = trajectory

    def message(self, k: int, t_s: float) -> EstimateMessage:
        return leader_message(k, t_s, *self.trajectory.state(t_s))


class LeaderVehicleCore:
    """Tracks the trajectory with u = k1 sig(p_ref - p) + k2 sig(v_ref - v) + a_ref + (k/m) v + g e_z."""

    def __init__(self, trajectory: Helix, params: VehicleParams, gains: PositionGains,
                 profile: ActuatorProfile, yaw_d_rad: float) -> None:
        self.trajectory = trajectory
        self.params = params
        self.gains = gains
        self.profile = profile
        self.yaw_d_rad = float(yaw_d_rad)
        self.drag_per_s = np.array([params.drag_x_kgps, params.drag_y_kgps, params.drag_z_kgps]) / params.mass_kg

    def step(self, k: int, t_s: float, p_m: np.ndarray, v_mps: np.ndarray,
             yaw_rad: float | None = None) -> OuterOutput:
        p_ref, v_ref, a_ref = self.trajectory.state(t_s)
        g = self.params.gravity_mps2
        u = (self.gains.k1 * sig(p_ref - p_m, self.gains.alpha1) + self.gains.k2 * sig(v_ref - v_mps, self.gains.alpha2)
             + a_ref + self.drag_per_s * v_mps)
        u[2] += g
        u_lim, saturated = limit_command(u, self.profile, g)
        thrust_n, att_d = desired_thrust_attitude(u_lim, self.yaw_d_rad, self.params.mass_kg, yaw_rad)
        accel = commanded_acceleration(u_lim, np.asarray(v_mps, float), self.drag_per_s, g)
        msg = leader_message(k, t_s, np.asarray(p_m, float), np.asarray(v_mps, float), accel)
        return OuterOutput(thrust_n, att_d, msg, u, saturated)
