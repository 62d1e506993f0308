"""Settling-time bounds of the paper, computed as it implies, and checked.

- Observer, (15): each Delta_i obeys (14) exactly, so it reaches 0 at
  t_i* = |Delta_i(0)|^(1-a) / (eta (1-a)) (the paper's V^(1-a_bar) / (eta_bar (1-a_bar)) is
  the same number). xhat - 1 x_0 = H^-1 Delta, so follower i's estimate is exact once every
  Delta_j with (H^-1)_ij != 0 is zero: its bound is the max of those t_j*. Exact for the
  continuous exchange (10)-(12) assumes.
- Position, (31)-(33), and attitude, (43)-(44): c is minus the largest V' (W') on the unit
  level set V = 1 (W = 1). We search that set (random points scaled onto it with the
  dilation of (27), plus the points with zero velocity error). V' of (25) and W' of (42)
  vanish wherever the velocity error does, and such points lie on every level set, so the
  largest V' there is 0: c = 0, (31) and (44) do not hold with c > 0, and (33), (43) give no
  bound. ``LyapunovConstant.positive`` says so; the caller must not print a bound then.
  As an estimate (not a bound), ``nominal_settling_time`` integrates the error system itself
  ((23) or (40)) from the initial errors: the time the paper's argument would bound,
  under continuous exchange and perfect inner loops.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.finite_time import finite_time_exponent, sig
from agents.graph import Graph


def observer_bounds_s(graph: Graph, est0: np.ndarray, leader0: np.ndarray, eta: float, alpha: float) -> np.ndarray:
    """(15) on one axis: per follower (in label order), the time its estimate becomes exact.

    est0: (N,) initial estimates; leader0: the leader's value at t0.
    """
    a = graph.adjacency
    n = graph.n_followers
    full = np.concatenate([[leader0], est0])
    delta = np.array([sum(a[i, j] * (full[i] - full[j]) for j in range(n + 1)) for i in range(1, n + 1)])
    t_star = np.abs(delta) ** (1.0 - alpha) / (eta * (1.0 - alpha))  # (15)
    reach = np.abs(np.linalg.inv(graph.h)) > 1e-12
    return np.array([t_star[reach[i]].max(initial=0.0) for i in range(n)])


@dataclass(frozen=True)
class LyapunovConstant:
    c: float  # -max V' on V = 1
    positive: bool
    samples: int


def _position_v_and_vdot(graph: Graph, k1: float, k2: float, a1: float, ex: np.ndarray, ev: np.ndarray):
    """V of (24) and V' along (23) for a batch of points ex, ev: (M, N)."""
    a = graph.adjacency
    n = graph.n_followers
    a2 = finite_time_exponent(a1)
    m = ex.shape[0]
    ex0 = np.concatenate([np.zeros((m, 1)), ex], axis=1)  # e_0 = 0 for the leader
    ev0 = np.concatenate([np.zeros((m, 1)), ev], axis=1)
    v = (ev ** 2).sum(axis=1)
    grad_x = np.zeros((m, n + 1))
    dev = np.zeros((m, n))
    for i in range(1, n + 1):
        for j in range(n + 1):
            if a[i, j] == 0.0:
                continue
            w = 2.0 * a[i, j] if j == 0 else a[i, j]  # a'_i0 = 2 a_i0 of (24)
            d = ex0[:, i] - ex0[:, j]
            v += w * k1 * np.abs(d) ** (1 + a1) / (1 + a1)
            s = w * k1 * sig(d, a1)
            grad_x[:, i] += s
            grad_x[:, j] -= s
            dev[:, i - 1] -= a[i, j] * (k1 * sig(d, a1) + k2 * sig(ev0[:, i] - ev0[:, j], a2))  # (23)
    vdot = (grad_x[:, 1:] * ev).sum(axis=1) + (2.0 * ev * dev).sum(axis=1)
    return v, vdot


def position_lyapunov_constant(graph: Graph, k1: float, k2: float, alpha1: float,
                               rng: np.random.Generator, samples: int = 20000) -> LyapunovConstant:
    """c_1 of (31): -max V'(23) over V(24) = 1."""
    n = graph.n_followers
    kappa = alpha1
    zx = rng.standard_normal((samples, n))
    zv = rng.standard_normal((samples, n))
    zv[: samples // 10] = 0.0  # the points with zero velocity error
    v, _ = _position_v_and_vdot(graph, k1, k2, alpha1, zx, zv)
    eps = v ** -0.5  # dilation (27): V(eps^(2/(1+k)) x, eps v) = eps^2 V
    ex, ev = zx * (eps ** (2.0 / (1.0 + kappa)))[:, None], zv * eps[:, None]
    _, vdot = _position_v_and_vdot(graph, k1, k2, alpha1, ex, ev)
    c = -float(vdot.max())
    return LyapunovConstant(c, c > 1e-9, samples)


def attitude_lyapunov_constant(k3: float, k4: float, alpha3: float, rng: np.random.Generator,
                               samples: int = 20000) -> LyapunovConstant:
    """c_2 of (44): -max W'(42) over W(41) = 1."""
    a4 = finite_time_exponent(alpha3)
    e = rng.standard_normal(samples)
    de = rng.standard_normal(samples)
    de[: samples // 10] = 0.0
    w = k3 * np.abs(e) ** (1 + alpha3) / (1 + alpha3) + 0.5 * de ** 2
    eps = w ** -0.5
    e, de = e * eps ** (2.0 / (1.0 + alpha3)), de * eps
    wdot = -k4 * np.abs(de) ** (1 + a4)  # (42)
    c = -float(wdot.max())
    return LyapunovConstant(c, c > 1e-9, samples)


def nominal_settling_time(rhs, x0: np.ndarray, n_pos: int, tolerance: float, horizon_s: float = 30.0,
                          dt_s: float = 1e-3):
    """Integrate x' = rhs(x) (RK4) and return the last time any of the first n_pos states is
    above the tolerance (inf if still above at the horizon).

    x0 of shape (dim,) gives a float; a batch x0 of shape (M, dim) gives M times, integrated
    together (rhs must take the batch along the leading axis, as position_error_rhs and
    attitude_error_rhs do): one Python loop for all of them, the same numbers as M calls."""
    x = np.array(x0, dtype=float)
    last = np.zeros(x.shape[:-1])
    steps = int(round(horizon_s / dt_s))
    for k in range(steps):
        above = (np.abs(x[..., :n_pos]) > tolerance).any(axis=-1)
        last = np.where(above, (k + 1) * dt_s, last)
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * dt_s * k1)
        k3 = rhs(x + 0.5 * dt_s * k2)
        k4 = rhs(x + dt_s * k3)
        x = x + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    out = np.where(last >= horizon_s, np.inf, last)
    return float(out) if out.ndim == 0 else out


def position_error_rhs(graph: Graph, k1: float, k2: float, alpha1: float):
    """x = [e_x (N), e_v (N)] -> x' of (23) on one axis (e_0 = 0 for the leader)."""
    a = graph.adjacency[1:, :]  # (N, N+1): rows are followers, columns every node
    n = graph.n_followers
    a2 = finite_time_exponent(alpha1)

    def rhs(x):  # x: (..., 2N), a batch along the leading axes
        zero = np.zeros(x.shape[:-1] + (1,))
        ex = np.concatenate([zero, x[..., :n]], axis=-1)
        ev = np.concatenate([zero, x[..., n:]], axis=-1)
        dx = ex[..., 1:, None] - ex[..., None, :]
        dv = ev[..., 1:, None] - ev[..., None, :]
        dev = -(a * (k1 * sig(dx, alpha1) + k2 * sig(dv, a2))).sum(axis=-1)
        return np.concatenate([x[..., n:], dev], axis=-1)
    return rhs


def attitude_error_rhs(k3: float, k4: float, alpha3: float):
    """x = [e, e'] -> x' of (40)."""
    a4 = finite_time_exponent(alpha3)
    return lambda x: np.stack([x[..., 1], -k3 * sig(x[..., 0], alpha3) - k4 * sig(x[..., 1], a4)], axis=-1)
