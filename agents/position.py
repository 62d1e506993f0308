"""Distributed finite-time position law (19)-(21), per follower.

    u_i = sum_j a_ij [ k1 sig^a1(xhat_i - xhat_j - x_i + x_j + d_ij)
                       + k2 sig^a2(vhat_i - vhat_j - v_i + v_j) ] + vhat_i' + (k/m) v_i + g e_z

with d_ij = d_i0 - d_j0 and a2 = 2 a1 / (1 + a1). The + g e_z departs from the paper (docs/design/departures.md): (21)
prints -g, but (17) has -g in the plant, so compensation needs +g. With the leader as a
neighbour, xhat_0 = x_0 and vhat_0 = v_0, and its term is the error (22) itself.
Closed with (17) this gives the error system (23).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.finite_time import finite_time_exponent, sig_scalar
from agents.jit import kernel


@dataclass(frozen=True)
class PositionGains:
    """k_{i,1}, k_{i,2} > 0 and 0 < alpha_{i,1} < 1 of (19)-(21), and the gain rule.

    degree_cap D: the largest total weight sum_j w_ij an agent's sums in (19)-(21) may carry
    (``law_weights``). inf: the law as printed, w_ij = a_ij. Scenario files default to 3, the
    largest of Section IV's graph (follower 1: the leader and two followers), where it changes
    nothing.
    """

    k1: float = 10.0
    k2: float = 10.0
    alpha1: float = 0.7
    degree_cap: float = math.inf

    def __post_init__(self) -> None:
        if not (self.k1 > 0 and self.k2 > 0):
            raise ValueError(f"position gains k1, k2 must be positive, got {self.k1}, {self.k2}")
        if not 0.0 < self.alpha1 < 1.0:
            raise ValueError(f"position exponent alpha1 must be in (0, 1), got {self.alpha1}")
        if not self.degree_cap > 1.0:
            raise ValueError(f"degree_cap must be more than 1 (the leader's link is never scaled), got {self.degree_cap}")

    @property
    def alpha2(self) -> float:
        return finite_time_exponent(self.alpha1)

    def law_weights(self, weights: np.ndarray, leader_index: int) -> np.ndarray:
        """The weights w_ij of follower i's sums in (19)-(21), from its a_ij (n,) and the index
        of the leader among them (-1: not a neighbour). The gain rule (docs/design/departures.md):

            w_i0 = a_i0,   w_ij = c_i a_ij (j a follower),   c_i = min(1, (D - a_i0) / sum_j a_ij),

        so that no agent's feedback is stiffer than D links of the paper's gains, and the
        leader's link, which alone ties the swarm's collective mode to the leader, keeps its
        full gain. Theory: this is (19)-(21) on the graph with leader weight a_i0 / c_i and
        follower i's whole sum scaled by c_i > 0; with the velocity term of the Lyapunov
        function (25) weighted by 1 / c_i, V' is what it is in the paper (<= 0, zero only at
        consensus), and the closed loop keeps its homogeneity, so Theorem 2 holds as stated.
        c_i = 1 (the weights themselves, bit for bit) wherever sum_j a_ij <= D.
        """
        w = np.array(weights, dtype=float)
        b = float(w[leader_index]) if leader_index >= 0 else 0.0
        f = float(w.sum()) - b
        if not f > 0.0 or f + b <= self.degree_cap:
            return w
        c = (self.degree_cap - b) / f
        if not c > 0.0:
            raise ValueError(f"degree_cap {self.degree_cap} leaves no weight for the follower links "
                             f"(leader weight {b})")
        out = w * c
        if leader_index >= 0:
            out[leader_index] = w[leader_index]
        return out


def position_command(gains: PositionGains, weights: np.ndarray,
                     p_est_m: np.ndarray, v_est_mps: np.ndarray, v_est_rate_mps2: np.ndarray,
                     p_m: np.ndarray, v_mps: np.ndarray, offset_m: np.ndarray,
                     nb_p_est_m: np.ndarray, nb_v_est_mps: np.ndarray, nb_p_m: np.ndarray,
                     nb_v_mps: np.ndarray, nb_offset_m: np.ndarray,
                     drag_per_s: np.ndarray, gravity_mps2: float) -> np.ndarray:
    """u_i of (19)-(21), an acceleration command in m/s^2 (ENU), shape (3,).

    Own quantities are (3,); neighbour ones (n, 3), rows matching weights (n,).
    drag_per_s is (k_x, k_y, k_z) / m. The numpy form of the compiled ``position_command_xyz``.
    """
    weights = np.asarray(weights, dtype=float)
    n = len(weights)

    def arr(a, shape=(3,)):
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape))
    offset_diff = np.asarray(offset_m, dtype=float) - np.asarray(nb_offset_m, dtype=float)  # d_ij = d_i0 - d_j0
    nb = [arr(a, (n, 3)) for a in (offset_diff, nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps)]
    return np.array(position_command_xyz(gains.k1, gains.k2, gains.alpha1, gains.alpha2, weights, arr(p_est_m),
                                         arr(v_est_mps), arr(v_est_rate_mps2), arr(p_m), arr(v_mps), *nb,
                                         arr(drag_per_s), float(gravity_mps2)))


@kernel
def position_command_xyz(k1, k2, a1, a2, weights, p_est_m, v_est_mps, v_est_rate_mps2, p_m, v_mps,
                         offset_diff_m, nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps, drag_per_s,
                         gravity_mps2):
    """u_i of (19)-(21) compiled (the outer loop's hot path), as (u_x, u_y, u_z).

    k1, k2, a1, a2: the gains and exponents; own quantities (3,) arrays; weights (n,);
    offset_diff_m and the neighbour quantities (n, 3), offset_diff_m holding d_ij = d_i0 - d_j0.
    """
    pex, pey, pez = p_est_m[0], p_est_m[1], p_est_m[2]
    vex, vey, vez = v_est_mps[0], v_est_mps[1], v_est_mps[2]
    px, py, pz = p_m[0], p_m[1], p_m[2]
    vx, vy, vz = v_mps[0], v_mps[1], v_mps[2]
    fx = fy = fz = 0.0
    for n in range(weights.shape[0]):  # each neighbour's values read in place (a row view costs two atomic counts)
        w = weights[n]
        # k1 sig^a1(xhat_i - xhat_j - x_i + x_j + d_ij) + k2 sig^a2(vhat_i - vhat_j - v_i + v_j)
        fx += w * (k1 * sig_scalar((pex - nb_p_est_m[n, 0]) - (px - nb_p_m[n, 0]) + offset_diff_m[n, 0], a1)
                   + k2 * sig_scalar((vex - nb_v_est_mps[n, 0]) - (vx - nb_v_mps[n, 0]), a2))
        fy += w * (k1 * sig_scalar((pey - nb_p_est_m[n, 1]) - (py - nb_p_m[n, 1]) + offset_diff_m[n, 1], a1)
                   + k2 * sig_scalar((vey - nb_v_est_mps[n, 1]) - (vy - nb_v_mps[n, 1]), a2))
        fz += w * (k1 * sig_scalar((pez - nb_p_est_m[n, 2]) - (pz - nb_p_m[n, 2]) + offset_diff_m[n, 2], a1)
                   + k2 * sig_scalar((vez - nb_v_est_mps[n, 2]) - (vz - nb_v_mps[n, 2]), a2))
    return (fx + v_est_rate_mps2[0] + drag_per_s[0] * vx, fy + v_est_rate_mps2[1] + drag_per_s[1] * vy,
            fz + v_est_rate_mps2[2] + drag_per_s[2] * vz + gravity_mps2)  # docs/design/departures.md: +g, not the printed -g
