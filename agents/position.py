"""Distributed finite-time position law (19)-(21), per follower.

    u_i = sum_j a_ij [ k1 sig^a1(xhat_i - xhat_j - x_i + x_j + d_ij)
                       + k2 sig^a2(vhat_i - vhat_j - v_i + v_j) ] + vhat_i' + (k/m) v_i + g e_z

with d_ij = d_i0 - d_j0 and a2 = 2 a1 / (1 + a1). The + g e_z is DESIGN.md item 1: (21)
prints -g, but (17) has -g in the plant, so compensation needs +g. With the leader as a
neighbour, xhat_0 = x_0 and vhat_0 = v_0, and its term is the error (22) itself.
Closed with (17) this gives the error system (23).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.finite_time import finite_time_exponent, sig


@dataclass(frozen=True)
class PositionGains:
    """k_{i,1}, k_{i,2} > 0 and 0 < alpha_{i,1} < 1 of (19)-(21)."""

    k1: float = 10.0
    k2: float = 10.0
    alpha1: float = 0.7

    def __post_init__(self) -> None:
        if not (self.k1 > 0 and self.k2 > 0):
            raise ValueError(f"position gains k1, k2 must be positive, got {self.k1}, {self.k2}")
        if not 0.0 < self.alpha1 < 1.0:
            raise ValueError(f"position exponent alpha1 must be in (0, 1), got {self.alpha1}")

    @property
    def alpha2(self) -> float:
        return finite_time_exponent(self.alpha1)


def position_command(gains: PositionGains, weights: np.ndarray,
                     p_est_m: np.ndarray, v_est_mps: np.ndarray, v_est_rate_mps2: np.ndarray,
                     p_m: np.ndarray, v_mps: np.ndarray, offset_m: np.ndarray,
                     nb_p_est_m: np.ndarray, nb_v_est_mps: np.ndarray, nb_p_m: np.ndarray,
                     nb_v_mps: np.ndarray, nb_offset_m: np.ndarray,
                     drag_per_s: np.ndarray, gravity_mps2: float) -> np.ndarray:
    """u_i of (19)-(21), an acceleration command in m/s^2 (ENU), shape (3,).

    Own quantities are (3,); neighbour ones (n, 3), rows matching weights (n,).
    drag_per_s is (k_x, k_y, k_z) / m.
    """
    pos_err = (p_est_m - nb_p_est_m) - (p_m - nb_p_m) + (offset_m - nb_offset_m)
    vel_err = (v_est_mps - nb_v_est_mps) - (v_mps - nb_v_mps)
    feedback = weights @ (gains.k1 * sig(pos_err, gains.alpha1) + gains.k2 * sig(vel_err, gains.alpha2))
    u = feedback + v_est_rate_mps2 + drag_per_s * v_mps
    u[2] += gravity_mps2  # DESIGN.md item 1: +g, not the printed -g
    return u
