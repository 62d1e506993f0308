"""The signed power sig^a(x) = |x|^a sgn(x) of (14), in numpy and scalar forms."""
from __future__ import annotations

import math

import numpy as np


def sig(x, alpha):
    """sig^alpha(x) = |x|^alpha * sgn(x), elementwise (numpy). sig(0) = 0."""
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.abs(x) ** alpha


def finite_time_decay_rate(x, eta, alpha, dt_s: float | None):
    """The mean rate of x' = -eta sig^alpha(x) over a step of dt_s, from x (elementwise).

    The exact solution of (14) is |x(t)|^(1-a) = |x0|^(1-a) - (1-a) eta t until it reaches 0
    (the settling time of (15)); (x(dt) - x0) / dt is then the rate that moves a sampled
    system exactly along it. Unlike -eta sig^alpha(x) held over the step, it never
    overshoots zero, so the sampled law does not chatter. dt_s None or 0: -eta sig^alpha(x).
    """
    x = np.asarray(x, dtype=float)
    eta = np.asarray(eta, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    if not dt_s:
        return -eta * sig(x, alpha)
    a = 1.0 - alpha
    remaining = np.maximum(np.abs(x) ** a - a * eta * dt_s, 0.0)
    return (np.sign(x) * remaining ** (1.0 / a) - x) / dt_s


def sig_scalar(x: float, alpha: float) -> float:
    """Scalar sig^alpha(x), for the inner loop's hot path."""
    return math.copysign(abs(x) ** alpha, x) if x != 0.0 else 0.0


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def finite_time_exponent(alpha: float) -> float:
    """The paired exponent 2 alpha / (1 + alpha) of (19)-(21) and (36)-(38)."""
    return 2.0 * alpha / (1.0 + alpha)
