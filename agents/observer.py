"""Distributed finite-time observer (10)-(12) of the leader's state, per follower.

Position part, for each axis (eta_k, alpha_k per axis):

    xhat_i' = (1 / sum_j a_ij) [ sum_j a_ij xhat_j' - eta sig^alpha( sum_j a_ij (xhat_i - xhat_j) ) ]

The velocity estimate vhat_i uses the same law on velocities, with the leader's
acceleration in place of its velocity (DESIGN.md item 4). For the leader as a neighbour
(j = 0): xhat_0 = x_0, xhat_0' = v_0, vhat_0 = v_0, vhat_0' = a_0.

It needs each neighbour's estimate and its rate (DESIGN.md item 5): the caller passes
them in, already brought to the current time. No state of its own; the law is written once,
compiled (``consensus_rate_xyz``, the hot path), and ``consensus_rate`` is its numpy form.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.finite_time import decay_rate_scalar


@dataclass(frozen=True)
class ObserverGains:
    """eta_1..3 > 0 and 0 < alpha_1..3 < 1 of (10)-(12), one per axis (x, y, z)."""

    eta: tuple[float, float, float] = (10.0, 10.0, 10.0)
    alpha: tuple[float, float, float] = (0.7, 0.7, 0.7)

    def __post_init__(self) -> None:
        if len(self.eta) != 3 or min(self.eta) <= 0.0:
            raise ValueError(f"observer eta must be 3 positive numbers, got {self.eta}")
        if len(self.alpha) != 3 or not all(0.0 < a < 1.0 for a in self.alpha):
            raise ValueError(f"observer alpha must be 3 numbers in (0, 1), got {self.alpha}")


def consensus_rate(own: np.ndarray, weights: np.ndarray, neighbour_values: np.ndarray,
                   neighbour_rates: np.ndarray, gains: ObserverGains, dt_s: float | None = None) -> np.ndarray:
    """The right-hand side of (10)-(12) for one follower.

    own: (3,) the follower's estimate; weights: (n,) a_ij; neighbour_values, neighbour_rates:
    (n, 3) the neighbours' estimates and estimate rates. Returns the (3,) estimate rate.

    dt_s: the step the rate will be held for. Given, the term -eta sig^alpha(Delta_i) is
    replaced by its exact mean over the step (agents.finite_time.finite_time_decay_rate), so
    that Delta_i follows the solution of (14) step by step instead of chattering around 0
    (at 100 Hz the plain term limit-cycles at |Delta| ~ (eta dt)^(1/(1-alpha)) ~ 5e-4 m and
    its rate noise, ~0.05 m/s^2, goes straight into (19)-(21) as vhat'). None: the
    continuous law as printed.

    The numpy form of the compiled ``consensus_rate_xyz``, which holds the law.
    """
    weights = np.asarray(weights, dtype=float)
    if weights.sum() <= 0.0:
        raise ValueError("a follower observer needs at least one neighbour")
    n = len(weights)
    return np.array(consensus_rate_xyz(np.asarray(own, dtype=float).reshape(3), weights,
                                       np.asarray(neighbour_values, dtype=float).reshape(n, 3),
                                       np.asarray(neighbour_rates, dtype=float).reshape(n, 3),
                                       np.asarray(gains.eta, dtype=float), np.asarray(gains.alpha, dtype=float),
                                       float(dt_s or 0.0)))


@njit(cache=True)
def consensus_rate_xyz(own, weights, neighbour_values, neighbour_rates, eta, alpha, dt_s):
    """``consensus_rate`` compiled (the outer loop's hot path): own (3,), weights (n,),
    neighbour_values and neighbour_rates (n, 3), eta and alpha (3,) arrays; dt_s 0 for the
    continuous law. Returns the rate (x, y, z). The weights must sum to more than 0."""
    total = 0.0
    dx = dy = dz = 0.0  # Delta_i = sum_j a_ij (xhat_i - xhat_j)
    rx = ry = rz = 0.0  # sum_j a_ij xhat_j'
    ox, oy, oz = own[0], own[1], own[2]
    for n in range(weights.shape[0]):
        w = weights[n]
        total += w
        dx += w * (ox - neighbour_values[n, 0])
        dy += w * (oy - neighbour_values[n, 1])
        dz += w * (oz - neighbour_values[n, 2])
        rx += w * neighbour_rates[n, 0]
        ry += w * neighbour_rates[n, 1]
        rz += w * neighbour_rates[n, 2]
    return ((rx + decay_rate_scalar(dx, eta[0], alpha[0], dt_s)) / total,  # (14)
            (ry + decay_rate_scalar(dy, eta[1], alpha[1], dt_s)) / total,
            (rz + decay_rate_scalar(dz, eta[2], alpha[2], dt_s)) / total)
