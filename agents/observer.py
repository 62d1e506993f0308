"""Distributed finite-time observer (10)-(12) of the leader's state, per follower.

Position part, for each axis (eta_k, alpha_k per axis):

    xhat_i' = (1 / sum_j a_ij) [ sum_j a_ij xhat_j' - eta sig^alpha( sum_j a_ij (xhat_i - xhat_j) ) ]

The velocity estimate vhat_i uses the same law on velocities, with the leader's
acceleration in place of its velocity (DESIGN.md item 4). For the leader as a neighbour
(j = 0): xhat_0 = x_0, xhat_0' = v_0, vhat_0 = v_0, vhat_0' = a_0.

It needs each neighbour's estimate and its rate (DESIGN.md item 5): the caller passes
them in, already brought to the current time. No state of its own; the law is written once
in floats per axis (``consensus_rate_xyz``, the hot path) and ``consensus_rate`` is its numpy form.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.finite_time import finite_time_decay_rates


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

    The numpy form of ``consensus_rate_xyz``, which holds the law.
    """
    return np.array(consensus_rate_xyz(np.asarray(own, dtype=float).tolist(),
                                       np.asarray(weights, dtype=float).tolist(),
                                       np.asarray(neighbour_values, dtype=float).tolist(),
                                       np.asarray(neighbour_rates, dtype=float).tolist(), gains, dt_s))


def consensus_rate_xyz(own, weights, neighbour_values, neighbour_rates, gains: ObserverGains,
                       dt_s: float | None = None) -> tuple[float, float, float]:
    """``consensus_rate`` in floats (the outer loop's hot path): own a 3-sequence, weights n
    floats, neighbour_values and neighbour_rates n 3-sequences each; returns the rate (x, y, z)."""
    total = 0.0
    dx = dy = dz = 0.0  # Delta_i = sum_j a_ij (xhat_i - xhat_j)
    rx = ry = rz = 0.0  # sum_j a_ij xhat_j'
    ox, oy, oz = own
    for w, value, rate in zip(weights, neighbour_values, neighbour_rates):
        total += w
        dx += w * (ox - value[0])
        dy += w * (oy - value[1])
        dz += w * (oz - value[2])
        rx += w * rate[0]
        ry += w * rate[1]
        rz += w * rate[2]
    if total <= 0.0:
        raise ValueError("a follower observer needs at least one neighbour")
    decay = finite_time_decay_rates([dx, dy, dz], gains.eta, gains.alpha, dt_s)  # (14)
    return (rx + decay[0]) / total, (ry + decay[1]) / total, (rz + decay[2]) / total
