"""One follower's outer loop: observer (10)-(12), position law (19)-(21), limits, (34).

The core of the follower agent process and of the reference simulator (the same object).
Inputs each step: the step index and sim time, the vehicle's own position and velocity,
and the latest message of each neighbour (from the previous step). Output: the attitude
and thrust setpoint, and the message to publish. Nothing global, no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.messages import EstimateMessage
from agents.observer import ObserverGains, consensus_rate
from agents.position import PositionGains, position_command
from agents.thrust_attitude import ActuatorProfile, desired_thrust_attitude, limit_command
from sim.vehicle import VehicleParams


def commanded_acceleration(u_mps2: np.ndarray, v_mps: np.ndarray, drag_per_s: np.ndarray,
                           gravity_mps2: float) -> np.ndarray:
    """The acceleration (17) gives for the (limited) command u: u - (k/m) v - g e_z."""
    a = u_mps2 - drag_per_s * v_mps
    a[2] -= gravity_mps2
    return a


@dataclass(frozen=True)
class OuterOutput:
    thrust_n: float
    att_d_rad: np.ndarray  # (theta_d, psi_d, phi_d)
    message: EstimateMessage
    u_mps2: np.ndarray  # the law's command before limits
    saturated: bool


class FollowerCore:
    def __init__(self, label: int, neighbours: dict[int, float], offsets_m: dict[int, np.ndarray],
                 params: VehicleParams, observer: ObserverGains, position: PositionGains,
                 profile: ActuatorProfile, yaw_d_rad: float, p_est0_m, v_est0_mps,
                 predict_neighbours: bool = True, dt_s: float | None = None) -> None:
        if not neighbours:
            raise ValueError(f"follower {label} has no neighbours")
        self.label = label
        self.neighbour_labels = tuple(sorted(neighbours))
        self.weights = np.array([neighbours[j] for j in self.neighbour_labels])
        self.offset_m = np.asarray(offsets_m[label], dtype=float)
        self.nb_offset_m = np.array([offsets_m[j] for j in self.neighbour_labels], dtype=float)
        self.params = params
        self.observer = observer
        self.position = position
        self.profile = profile
        self.yaw_d_rad = float(yaw_d_rad)
        self.predict_neighbours = predict_neighbours
        self.dt_s = dt_s  # the outer step: the observer's sig term is integrated exactly over it
        self.drag_per_s = np.array([params.drag_x_kgps, params.drag_y_kgps, params.drag_z_kgps]) / params.mass_kg
        self.p_est_m = np.array(p_est0_m, dtype=float)
        self.v_est_mps = np.array(v_est0_mps, dtype=float)
        self._rates = (np.zeros(3), np.zeros(3))
        self._t_last: float | None = None

    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        """What the follower publishes before its first step (step -1): estimate, zero rates."""
        self._t_last = t_s
        return EstimateMessage(self.label, -1, t_s, self.p_est_m, np.zeros(3), self.v_est_mps,
                               np.zeros(3), np.asarray(p_m, float), np.asarray(v_mps, float), np.zeros(3))

    def step(self, k: int, t_s: float, p_m: np.ndarray, v_mps: np.ndarray,
             inbox: dict[int, EstimateMessage], yaw_rad: float | None = None) -> OuterOutput:
        """One outer step at t_s; yaw_rad is the vehicle's current yaw (see (34) in thrust_attitude)."""
        # Bring the estimate to t with the rate of the last step (explicit Euler of (10)-(12)).
        if self._t_last is not None:
            dt = t_s - self._t_last
            self.p_est_m = self.p_est_m + dt * self._rates[0]
            self.v_est_mps = self.v_est_mps + dt * self._rates[1]
        self._t_last = t_s
        rows = []
        for j in self.neighbour_labels:
            msg = inbox.get(j)
            if msg is None:
                raise KeyError(f"follower {self.label}: no message yet from neighbour {j}")
            if self.predict_neighbours:
                pe, ve, p, v = msg.predicted(t_s)
            else:
                pe, ve, p, v = msg.p_est_m, msg.v_est_mps, msg.p_m, msg.v_mps
            rows.append((pe, msg.p_est_rate_mps, ve, msg.v_est_rate_mps2, p, v))
        nb = [np.array(col) for col in zip(*rows)]
        nb_p_est, nb_p_rate, nb_v_est, nb_v_rate, nb_p, nb_v = nb
        p_rate = consensus_rate(self.p_est_m, self.weights, nb_p_est, nb_p_rate, self.observer, self.dt_s)  # (10)-(12)
        v_rate = consensus_rate(self.v_est_mps, self.weights, nb_v_est, nb_v_rate, self.observer, self.dt_s)
        u = position_command(self.position, self.weights, self.p_est_m, self.v_est_mps, v_rate,
                             np.asarray(p_m, float), np.asarray(v_mps, float), self.offset_m,
                             nb_p_est, nb_v_est, nb_p, nb_v, self.nb_offset_m,
                             self.drag_per_s, self.params.gravity_mps2)  # (19)-(21)
        u_lim, saturated = limit_command(u, self.profile, self.params.gravity_mps2)
        thrust_n, att_d = desired_thrust_attitude(u_lim, self.yaw_d_rad, self.params.mass_kg, yaw_rad)  # (34)
        self._rates = (p_rate, v_rate)
        v_mps = np.asarray(v_mps, float)
        accel = commanded_acceleration(u_lim, v_mps, self.drag_per_s, self.params.gravity_mps2)
        msg = EstimateMessage(self.label, k, t_s, self.p_est_m, p_rate, self.v_est_mps, v_rate,
                              np.asarray(p_m, float), v_mps, accel)
        return OuterOutput(thrust_n, att_d, msg, u, saturated)
