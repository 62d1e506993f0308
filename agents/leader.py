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

from agents.finite_time import sig_scalar
from agents.follower import OuterOutput, floats3
from agents.follower_kernel import commanded_acceleration_xyz
from agents.messages import EstimateMessage
from agents.nominal import NominalVehicle
from agents.position import PositionGains
from agents.thrust_attitude import (
    ActuatorProfile,
    desired_thrust_attitude_xyz,
    limit_command_xyz,
    limit_constants,
)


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
        p, v, acc = self.state_xyz(t_s)
        return np.array(p), np.array(v), np.array(acc)

    def state_xyz(self, t_s: float) -> tuple[tuple[float, float, float], ...]:
        """``state`` as (x, y, z) tuples of floats."""
        r, w = self.radius_m, self.rate_radps
        a = w * t_s + self.phase_rad
        s, c = math.sin(a), math.cos(a)
        cx, cy, cz = self.center_m
        p = (cx + r * s, cy + r * c, cz + self.climb_mps * t_s)
        v = (r * w * c, -r * w * s, float(self.climb_mps))
        acc = (-r * w * w * s, -r * w * w * c, 0.0)
        return p, v, acc


def leader_message(k: int, t_s: float, p_m, v_mps, a_mps2) -> EstimateMessage:
    """The leader's state in the shape of an estimate (see agents/messages.py)."""
    return EstimateMessage(0, k, t_s, p_m, v_mps, v_mps, a_mps2, p_m, v_mps, a_mps2)


def leader_message_xyz(k: int, t_s: float, p_m, v_mps, a_mps2) -> EstimateMessage:
    """``leader_message`` from (x, y, z) tuples of floats."""
    return EstimateMessage.from_xyz(0, k, t_s, (p_m, v_mps, v_mps, a_mps2, p_m, v_mps, a_mps2))


class VirtualLeader:
    """The trajectory alone, no vehicle."""

    def __init__(self, trajectory: Helix) -> None:
        self.trajectory = trajectory

    def message(self, k: int, t_s: float) -> EstimateMessage:
        return leader_message_xyz(k, t_s, *self.trajectory.state_xyz(t_s))


class LeaderVehicleCore:
    """Tracks the trajectory with u = k1 sig(p_ref - p) + k2 sig(v_ref - v) + a_ref + (k/m) v + g e_z.

    The paper's flown leader as a controller (agents/controller.py): it steers by the trajectory
    alone, so it reads no neighbour (``neighbour_labels`` is empty)."""

    label = 0
    neighbour_labels: tuple[int, ...] = ()

    def __init__(self, trajectory: Helix, model: NominalVehicle, gains: PositionGains,
                 profile: ActuatorProfile, yaw_d_rad: float) -> None:
        self.trajectory = trajectory
        self.model = model
        self.gains = gains
        self.profile = profile
        self.yaw_d_rad = float(yaw_d_rad)
        self.drag_per_s = np.array(model.drag_per_s)
        self._drag = model.drag_per_s
        self._limits = limit_constants(profile, model.gravity_mps2)

    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        """What it publishes before its first step (step -1): its state and the law's acceleration."""
        return self.step(-1, t_s, p_m, v_mps).message

    def outer_step(self, k: int, t_s: float, p_m, v_mps, att_rad, inbox: dict) -> OuterOutput:
        """The controller interface: ``step`` with the attitude's yaw as the frame of (34)."""
        return self.step(k, t_s, p_m, v_mps, att_rad[1])

    def step(self, k: int, t_s: float, p_m: np.ndarray, v_mps: np.ndarray,
             yaw_rad: float | None = None) -> OuterOutput:
        p_ref, v_ref, a_ref = self.trajectory.state_xyz(t_s)
        p, v = floats3(p_m), floats3(v_mps)
        g = self.model.gravity_mps2
        k1, k2, a1, a2 = self.gains.k1, self.gains.k2, self.gains.alpha1, self.gains.alpha2
        kx, ky, kz = self._drag
        u = tuple(k1 * sig_scalar(p_ref[c] - p[c], a1) + k2 * sig_scalar(v_ref[c] - v[c], a2) + a_ref[c]
                  + self._drag[c] * v[c] for c in range(3))
        u = (u[0], u[1], u[2] + g)
        ux, uy, uz, saturated = limit_command_xyz(*u, *self._limits)
        frame_yaw = self.yaw_d_rad if yaw_rad is None else float(yaw_rad)
        thrust_n, theta_d, psi_d, phi_d = desired_thrust_attitude_xyz(ux, uy, uz, self.yaw_d_rad,
                                                                      self.model.mass_kg, frame_yaw)
        accel = commanded_acceleration_xyz(ux, uy, uz, *v, kx, ky, kz, g)
        msg = leader_message_xyz(k, t_s, p, v, accel)
        return OuterOutput(thrust_n, np.array([theta_d, psi_d, phi_d]), msg, np.array(u), saturated)


class ReportedLeader:
    """The leader flown by its own autopilot (a mission, or whatever a ground station has it fly):
    its agent steers nothing and publishes its vehicle's state as reported, the paper's virtual
    leader for the followers (x_0, v_0 of (10)-(12)).

    Its acceleration a_0 is not reported by the autopilot: it is estimated as the difference of
    the reported velocity over the time between two messages, a_k = (v_k - v_{k-1}) / (t_k - t_{k-1})
    (one outer step in lockstep and the reference simulator, which compute it alike); the first
    message, and one no later than the last, repeat the last estimate (0 at first); one earlier
    than the last is not differenced later. It carries the velocity's noise: white noise of
    sigma_v on the reported velocity (sim/sensors.py) is sqrt(2) sigma_v / dt on it."""

    label = 0
    neighbour_labels: tuple[int, ...] = ()

    def __init__(self) -> None:
        self._last: tuple[float, tuple[float, float, float]] | None = None  # (t_s, v_mps) of the last message
        self._accel = (0.0, 0.0, 0.0)

    def message(self, k: int, t_s: float, p_m, v_mps) -> EstimateMessage:
        """The step-k message at t_s from the reported position and velocity (ENU, m, m/s)."""
        p, v = floats3(p_m), floats3(v_mps)
        if self._last is None or t_s >= self._last[0]:
            if self._last is not None and t_s > self._last[0]:
                t0, v0 = self._last
                dt = t_s - t0
                self._accel = ((v[0] - v0[0]) / dt, (v[1] - v0[1]) / dt, (v[2] - v0[2]) / dt)
            self._last = (t_s, v)
        return leader_message_xyz(k, t_s, p, v, self._accel)
