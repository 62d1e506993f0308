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
from agents.observer import ObserverGains, consensus_rate_xyz
from agents.position import PositionGains, position_command_xyz
from agents.thrust_attitude import ActuatorProfile, desired_thrust_attitude_xyz, limit_command_xyz
from sim.vehicle import VehicleParams


def commanded_acceleration(u_mps2: np.ndarray, v_mps: np.ndarray, drag_per_s: np.ndarray,
                           gravity_mps2: float) -> np.ndarray:
    """The acceleration (17) gives for the (limited) command u: u - (k/m) v - g e_z."""
    return np.array(commanded_acceleration_xyz(*(np.asarray(a, dtype=float).tolist() for a in (u_mps2, v_mps, drag_per_s)),
                                               gravity_mps2))


def commanded_acceleration_xyz(u_mps2, v_mps, drag_per_s, gravity_mps2: float) -> tuple[float, float, float]:
    """``commanded_acceleration`` in floats, from 3-sequences."""
    (ux, uy, uz), (vx, vy, vz), (kx, ky, kz) = u_mps2, v_mps, drag_per_s
    return ux - kx * vx, uy - ky * vy, uz - kz * vz - gravity_mps2


def floats3(a) -> tuple[float, float, float]:
    """A 3-vector (array or sequence) as a tuple of Python floats."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        x, y, z = a.tolist()
        return x, y, z
    x, y, z = a
    return float(x), float(y), float(z)


@dataclass(frozen=True)
class OuterOutput:
    thrust_n: float
    att_d_rad: np.ndarray  # (theta_d, psi_d, phi_d)
    message: EstimateMessage
    u_mps2: np.ndarray  # the law's command before limits
    saturated: bool


class FollowerCore:
    """One follower's outer loop. All per-step arithmetic is in Python floats per axis (the
    ``*_xyz`` forms of the laws): on 3-vectors that is several times faster than numpy."""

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
        # The same, as floats for step(): a_ij and d_ij = d_i0 - d_j0 per neighbour.
        self._weights = tuple(self.weights.tolist())
        self._offset_diffs = tuple(tuple(row) for row in (self.offset_m - self.nb_offset_m).tolist())
        self._drag = floats3(self.drag_per_s)
        self._p_est = floats3(np.array(p_est0_m, dtype=float))
        self._v_est = floats3(np.array(v_est0_mps, dtype=float))
        self._rates = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._t_last: float | None = None

    @property
    def p_est_m(self) -> np.ndarray:
        """The observer's estimate of the leader's position (as of the last step)."""
        return np.array(self._p_est)

    @property
    def v_est_mps(self) -> np.ndarray:
        return np.array(self._v_est)

    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        """What the follower publishes before its first step (step -1): estimate, zero rates."""
        self._t_last = t_s
        zero = (0.0, 0.0, 0.0)
        return EstimateMessage(self.label, -1, t_s, self._p_est, zero, self._v_est, zero,
                               floats3(p_m), floats3(v_mps), zero)

    def step(self, k: int, t_s: float, p_m: np.ndarray, v_mps: np.ndarray,
             inbox: dict[int, EstimateMessage], yaw_rad: float | None = None) -> OuterOutput:
        """One outer step at t_s; yaw_rad is the vehicle's current yaw (see (34) in thrust_attitude)."""
        # Bring the estimate to t with the rate of the last step (explicit Euler of (10)-(12)).
        pe, ve = self._p_est, self._v_est
        if self._t_last is not None:
            dt = t_s - self._t_last
            (prx, pry, prz), (vrx, vry, vrz) = self._rates
            pe = (pe[0] + dt * prx, pe[1] + dt * pry, pe[2] + dt * prz)
            ve = (ve[0] + dt * vrx, ve[1] + dt * vry, ve[2] + dt * vrz)
            self._p_est, self._v_est = pe, ve
        self._t_last = t_s
        # The neighbours' messages (of the last step), brought to t.
        nb_pe, nb_pr, nb_ve, nb_vr, nb_p, nb_v = [], [], [], [], [], []
        for j in self.neighbour_labels:
            msg = inbox.get(j)
            if msg is None:
                raise KeyError(f"follower {self.label}: no message yet from neighbour {j}")
            if self.predict_neighbours:
                pe_j, ve_j, p_j, v_j = msg.predicted_xyz(t_s)
            else:
                pe_j, _, ve_j, _, p_j, v_j, _ = msg.xyz
            xyz = msg.xyz
            nb_pe.append(pe_j)
            nb_pr.append(xyz[1])
            nb_ve.append(ve_j)
            nb_vr.append(xyz[3])
            nb_p.append(p_j)
            nb_v.append(v_j)
        p, v = floats3(p_m), floats3(v_mps)
        g = self.params.gravity_mps2
        p_rate = consensus_rate_xyz(pe, self._weights, nb_pe, nb_pr, self.observer, self.dt_s)  # (10)-(12)
        v_rate = consensus_rate_xyz(ve, self._weights, nb_ve, nb_vr, self.observer, self.dt_s)
        u = position_command_xyz(self.position, self._weights, pe, ve, v_rate, p, v, self._offset_diffs,
                                 nb_pe, nb_ve, nb_p, nb_v, self._drag, g)  # (19)-(21)
        ux, uy, uz, saturated = limit_command_xyz(*u, self.profile, g)
        thrust_n, theta_d, psi_d, phi_d = desired_thrust_attitude_xyz(ux, uy, uz, self.yaw_d_rad,
                                                                      self.params.mass_kg, yaw_rad)  # (34)
        self._rates = (p_rate, v_rate)
        accel = commanded_acceleration_xyz((ux, uy, uz), v, self._drag, g)
        msg = EstimateMessage.from_xyz(self.label, k, t_s, (pe, p_rate, ve, v_rate, p, v, accel))
        return OuterOutput(thrust_n, np.array([theta_d, psi_d, phi_d]), msg, np.array(u), saturated)
