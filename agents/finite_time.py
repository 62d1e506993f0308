"""The signed power sig^a(x) = |x|^a sgn(x) of (14) and the exact-step decay of (14), in numpy
and compiled scalar forms.

The scalar forms are compiled with numba (``cache=True``: compiled once per machine, then
loaded), so that the outer loop runs as machine code; their powers are the C library's pow,
as Python's ``**``.
"""
from __future__ import annotations

import math

import numpy as np

from agents.jit import kernel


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
    The numpy form of ``decay_rate_scalar``, which holds the formula.
    """
    x, eta, alpha = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(eta, dtype=float),
                                        np.asarray(alpha, dtype=float))
    dt = float(dt_s or 0.0)
    rates = [decay_rate_scalar(xi, ei, ai, dt) for xi, ei, ai in zip(x.ravel().tolist(), eta.ravel().tolist(),
                                                                      alpha.ravel().tolist())]
    return np.array(rates, dtype=float).reshape(x.shape)


@kernel
def decay_rate_scalar(x: float, eta: float, alpha: float, dt_s: float) -> float:
    """``finite_time_decay_rate`` for one float (compiled; the observer's hot path). dt_s 0:
    the continuous -eta sig^alpha(x)."""
    if dt_s == 0.0:
        return -eta * sig_scalar(x, alpha)
    a = 1.0 - alpha
    # |x(dt)|^(1-a) = |x0|^(1-a) - (1-a) eta dt, floored at 0 once (14) has settled inside the step
    remaining = max(abs(x) ** a - a * eta * dt_s, 0.0)
    x_dt = remaining ** (1.0 / a) if remaining > 0.0 else 0.0  # |x(dt)| (0 ** (1 / a) is 0: no power taken)
    return ((math.copysign(x_dt, x) if x != 0.0 else 0.0) - x) / dt_s


@kernel
def finite_time_decay_plan(x, eta, alpha, dt_s, m):
    """The mean rate of x' = -eta sig^alpha(x) over step m (from m dt to (m + 1) dt) of the
    exact solution of (14) from x (the pipelined exchange, agents/observer.py). |x(0)| is |x|
    itself, not |x|^(1-a) taken back to the power 1 / (1-a) (which rounds twice)."""
    a = 1.0 - alpha
    p = abs(x) ** a
    r0 = max(p - a * eta * m * dt_s, 0.0) ** (1.0 / a) if m > 0 else abs(x)
    r1 = max(p - a * eta * (m + 1) * dt_s, 0.0) ** (1.0 / a)
    if x == 0.0:
        return 0.0
    return (r1 - r0) / dt_s if x > 0.0 else (r0 - r1) / dt_s  # sgn(x) (|x(t1)| - |x(t0)|) / dt


@kernel
def sig_scalar(x: float, alpha: float) -> float:
    """Scalar sig^alpha(x) = |x|^alpha sgn(x), sig(0) = 0 (compiled; the laws' hot path)."""
    return math.copysign(abs(x) ** alpha, x) if x != 0.0 else 0.0


def finite_time_exponent(alpha: float) -> float:
    """The paired exponent 2 alpha / (1 + alpha) of (19)-(21) and (36)-(38)."""
    return 2.0 * alpha / (1.0 + alpha)
