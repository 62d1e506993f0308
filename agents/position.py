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

from agents.finite_time import finite_time_exponent, sig_list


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
    drag_per_s is (k_x, k_y, k_z) / m. The numpy form of ``position_command_xyz``.
    """
    n = len(weights)

    def rows(a, shape=(3,)):
        return np.broadcast_to(np.asarray(a, dtype=float), shape).tolist()
    offset_diff = np.asarray(offset_m, dtype=float) - np.asarray(nb_offset_m, dtype=float)  # d_ij = d_i0 - d_j0
    nb = [rows(a, (n, 3)) for a in (offset_diff, nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps)]
    return np.array(position_command_xyz(gains, rows(weights, (n,)), rows(p_est_m), rows(v_est_mps),
                                         rows(v_est_rate_mps2), rows(p_m), rows(v_mps), *nb,
                                         rows(drag_per_s), float(gravity_mps2)))


def position_command_xyz(gains: PositionGains, weights, p_est_m, v_est_mps, v_est_rate_mps2, p_m, v_mps,
                         offset_diff_m, nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps, drag_per_s,
                         gravity_mps2: float) -> tuple[float, float, float]:
    """u_i of (19)-(21) in floats (the outer loop's hot path), as (u_x, u_y, u_z).

    Own quantities are 3-sequences; weights n floats; offset_diff_m and the neighbour
    quantities n 3-sequences each, offset_diff_m holding d_ij = d_i0 - d_j0.
    """
    k1, k2, a1, a2 = gains.k1, gains.k2, gains.alpha1, gains.alpha2
    pex, pey, pez = p_est_m
    vex, vey, vez = v_est_mps
    px, py, pz = p_m
    vx, vy, vz = v_mps
    errors = []  # per neighbour: the position error (3) then the velocity error (3)
    for d, pe, ve, p, v in zip(offset_diff_m, nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps):
        errors += ((pex - pe[0]) - (px - p[0]) + d[0],  # xhat_i - xhat_j - x_i + x_j + d_ij
                   (pey - pe[1]) - (py - p[1]) + d[1],
                   (pez - pe[2]) - (pz - p[2]) + d[2],
                   (vex - ve[0]) - (vx - v[0]),  # vhat_i - vhat_j - v_i + v_j
                   (vey - ve[1]) - (vy - v[1]),
                   (vez - ve[2]) - (vz - v[2]))
    s = sig_list(errors, [a1, a1, a1, a2, a2, a2] * (len(errors) // 6))
    fx = fy = fz = 0.0
    for n, w in enumerate(weights):
        i = 6 * n
        fx += w * (k1 * s[i] + k2 * s[i + 3])
        fy += w * (k1 * s[i + 1] + k2 * s[i + 4])
        fz += w * (k1 * s[i + 2] + k2 * s[i + 5])
    rx, ry, rz = v_est_rate_mps2
    kx, ky, kz = drag_per_s
    return (fx + rx + kx * vx, fy + ry + ky * vy,
            fz + rz + kz * vz + gravity_mps2)  # DESIGN.md item 1: +g, not the printed -g
