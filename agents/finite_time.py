"""The signed power sig^a(x) = |x|^a sgn(x) of (14), in numpy, list and scalar forms."""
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
    The numpy form of ``finite_time_decay_rates``, which holds the formula.
    """
    x, eta, alpha = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(eta, dtype=float),
                                        np.asarray(alpha, dtype=float))
    rates = finite_time_decay_rates(x.ravel().tolist(), eta.ravel().tolist(), alpha.ravel().tolist(), dt_s)
    return np.array(rates, dtype=float).reshape(x.shape)


def finite_time_decay_rates(x: list[float], eta, alpha, dt_s: float | None) -> list[float]:
    """``finite_time_decay_rate`` on lists of floats (one entry per axis; the outer loop's hot path)."""
    if not dt_s:
        return [-e * s for e, s in zip(eta, sig_list(x, alpha))]
    a = [1.0 - ai for ai in alpha]
    # |x(dt)|^(1-a) = |x0|^(1-a) - (1-a) eta dt, floored at 0 once (14) has settled inside the step
    remaining = [max(p - ai * ei * dt_s, 0.0) for p, ai, ei in zip(powers([abs(xi) for xi in x], a), a, eta)]
    x_dt = powers(remaining, [1.0 / ai for ai in a])  # |x(dt)|
    return [(_signed(m, xi) - xi) / dt_s for m, xi in zip(x_dt, x)]


def powers(bases: list[float], exponents) -> list[float]:
    """[b ** e for b, e in zip(bases, exponents)] for b >= 0, through numpy's power in one call.

    The laws take their powers here rather than with Python's ``**``: numpy's float64 power
    (a SIMD kernel where the CPU has one) and the C library's pow differ in the last bit for
    a few percent of inputs, and through sig^a near 0 such bits grow over a run (to ~1e-9 rad
    in the attitudes of the paper scenario). numpy is what the laws were written in, so the
    powers stay numpy's; one call per batch keeps its overhead small.
    """
    return np.power(np.array(bases, dtype=float), exponents).tolist()


def _signed(magnitude: float, x: float) -> float:
    """sgn(x) * magnitude, with sgn(0) = 0 (as np.sign)."""
    return math.copysign(magnitude, x) if x else 0.0


def sig_list(x: list[float], alpha) -> list[float]:
    """sig^alpha on a list of floats (alpha a float or one per entry), powers as ``powers``."""
    if not isinstance(alpha, (list, tuple)):
        alpha = [alpha] * len(x)
    return [_signed(m, xi) for m, xi in zip(powers([abs(xi) for xi in x], alpha), x)]


def sig_scalar(x: float, alpha: float) -> float:
    """Scalar sig^alpha(x), for the inner loop's hot path."""
    return math.copysign(abs(x) ** alpha, x) if x != 0.0 else 0.0


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def finite_time_exponent(alpha: float) -> float:
    """The paired exponent 2 alpha / (1 + alpha) of (19)-(21) and (36)-(38)."""
    return 2.0 * alpha / (1.0 + alpha)
