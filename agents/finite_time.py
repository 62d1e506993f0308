"""The signed power sig^a(x) = |x|^a sgn(x) of (14), in numpy and scalar forms."""
from __future__ import annotations

import math

import numpy as np


def sig(x, alpha):
    """sig^alpha(x) = |x|^alpha * sgn(x), elementwise (numpy). sig(0) = 0."""
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.abs(x) ** alpha


def sig_scalar(x: float, alpha: float) -> float:
    """Scalar sig^alpha(x), for the inner loop's hot path."""
    return math.copysign(abs(x) ** alpha, x) if x != 0.0 else 0.0


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def finite_time_exponent(alpha: float) -> float:
    """The paired exponent 2 alpha / (1 + alpha) of (19)-(21) and (36)-(38)."""
    return 2.0 * alpha / (1.0 + alpha)
