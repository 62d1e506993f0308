"""Distributed finite-time observer (10)-(12) of the leader's state, per follower.

Position part, for each axis (eta_k, alpha_k per axis):

    xhat_i' = (1 / sum_j a_ij) [ sum_j a_ij xhat_j' - eta sig^alpha( sum_j a_ij (xhat_i - xhat_j) ) ]

The velocity estimate vhat_i uses the same law on velocities, with the leader's
acceleration in place of its velocity (docs/design/departures.md). For the leader as a neighbour
(j = 0): xhat_0 = x_0, xhat_0' = v_0, vhat_0 = v_0, vhat_0' = a_0.

It needs each neighbour's estimate and its rate (docs/design/departures.md): the caller passes
them in, already brought to the current time. No state of its own; the law is written once,
compiled (``consensus_rate_xyz``, the hot path), and ``consensus_rate`` is its numpy form.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.decay_kernel import decay_plan_rates
from agents.finite_time import decay_rate_scalar
from agents.jit import kernel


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


@kernel
def consensus_rate_xyz(own, weights, neighbour_values, neighbour_rates, eta, alpha, dt_s):
    """``consensus_rate`` compiled (the outer loop's hot path): own (3,), weights (n,),
    neighbour_values and neighbour_rates (n, 3), eta and alpha (3,) arrays; dt_s 0 for the
    continuous law. Returns the rate (x, y, z). The weights must sum to more than 0."""
    dx, dy, dz, rx, ry, rz, total = consensus_sums_xyz(own, weights, neighbour_values, neighbour_rates)
    return rate_from_sums_xyz(dx, dy, dz, rx, ry, rz, total, eta, alpha, dt_s)


N_CONSENSUS_SUMS = 7  # consensus_sums_xyz's values: Delta_i (3), sum_j a_ij xhat_j' (3), sum_j a_ij
SUMS_TOTAL = 6  # where sum_j a_ij stands among them


@kernel
def consensus_sums_xyz(own, weights, neighbour_values, neighbour_rates):
    """The sums (10)-(12) are made of: Delta_i = sum_j a_ij (xhat_i - xhat_j) (3), sum_j a_ij
    xhat_j' (3) and sum_j a_ij, as (dx, dy, dz, rx, ry, rz, total)."""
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
    return dx, dy, dz, rx, ry, rz, total


@kernel
def rate_from_sums_xyz(dx, dy, dz, rx, ry, rz, total, eta, alpha, dt_s):
    """(10)-(12) from their sums (``consensus_sums_xyz``), with the decay of (14) integrated
    exactly over dt_s (0: the continuous law). Returns the rate (x, y, z)."""
    return ((rx + decay_rate_scalar(dx, eta[0], alpha[0], dt_s)) / total,  # (14)
            (ry + decay_rate_scalar(dy, eta[1], alpha[1], dt_s)) / total,
            (rz + decay_rate_scalar(dz, eta[2], alpha[2], dt_s)) / total)


# --- The pipelined exchange -----------------------------------------------------------------
# (10) makes each rate depend on the neighbours' rates of the same instant. "jacobi" (the
# default) uses the neighbours' rates of the last step: one Jacobi sweep per step of H r = s,
# which needs about 250 Hz on the paper's graph to settle in 0.6 s. "pipelined" (research and
# tables: research/observer_exchange) lets each agent publish its planned rates for the next
# M steps as well: the sources of those steps are known ahead (the closed-form decay of (14)
# from the current Delta_i, the leader's v0 + m dt a0), so every planned entry gets one more
# sweep per step before it is used, with Chebyshev weights along the pipeline, the
# unexpected part of the agent's own source (the innovation) taken out of the sweep and fed
# back through a heavy-ball filter. Its continuous-time limit is (10)-(12) unchanged; it
# meets 0.6 s at 50 and 100 Hz on the paper scenario.

EXCHANGES = ("jacobi", "pipelined")


@dataclass(frozen=True)
class ObserverExchange:
    """How the followers exchange the observer's rates.

    kind: "jacobi" or "pipelined"; steps: M, the planned steps each message carries
    (pipelined); jacobi_radius: the largest eigenvalue of D^-1 A of the graph
    (``Graph.jacobi_radius``), the one graph-wide constant the pipelined weights need.
    """

    kind: str = "jacobi"
    steps: int = 10
    jacobi_radius: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in EXCHANGES:
            raise ValueError(f"exchange must be one of {EXCHANGES}, got {self.kind!r}")
        if not (isinstance(self.steps, int) and 1 <= self.steps <= 100):
            raise ValueError(f"pipeline_steps must be an integer in 1..100, got {self.steps!r}")
        if not -1.0 < self.jacobi_radius < 1.0:
            raise ValueError(f"jacobi_radius must be in (-1, 1), got {self.jacobi_radius}")

    @property
    def plan_size(self) -> int:
        """Floats of planned rates per message: M steps x (position, velocity) x 3 axes."""
        return 6 * self.steps if self.kind == "pipelined" else 0

    def weights(self) -> np.ndarray:
        """[gamma, w_hb, beta_hb, omega_0 .. omega_M+1] for ``pipelined_rates``.

        The spectrum of D^-1 A is taken in [-1, lambda_max] (-1 bounds every graph): gamma
        and the Chebyshev omegas of that interval along the pipeline; the heavy ball of the
        innovation for mu = 1 - lambda in [1 - lambda_max, 2].
        """
        lmin, lmax, m = -1.0, self.jacobi_radius, self.steps
        gamma = 2.0 / (2.0 - lmax - lmin)
        sigma = gamma * (lmax - lmin) / 2.0
        omega = np.ones(m + 2)
        if m >= 1:
            omega[2] = 2.0 / (2.0 - sigma ** 2)
            for n in range(2, m + 1):
                omega[n + 1] = 1.0 / (1.0 - sigma ** 2 * omega[n] / 4.0)
        mu0, mu1 = 1.0 - lmax, 1.0 - lmin
        w_hb = 4.0 / (np.sqrt(mu0) + np.sqrt(mu1)) ** 2
        kappa = mu1 / mu0
        beta_hb = ((np.sqrt(kappa) - 1.0) / (np.sqrt(kappa) + 1.0)) ** 2
        return np.concatenate([[gamma, w_hb, beta_hb], omega])


def one_sweep_loop_radius(graph) -> float:
    """The spectral radius of the Jacobi exchange's closed loop near zero (agents.graph.Graph).

    With one sweep per step each follower's rate is r_i(k) = (sum_j a_ij r_j(k-1) + s_i(k)) / d_i,
    and near zero the exact-step decay of (14) is deadbeat, s_i = -Delta_i / dt; Delta then moves
    by dt (H r)_i. On (Delta, r(k-1)) that is the linear map
        [[I - H D^-1, H D^-1 A], [-D^-1, D^-1 A]]   (dt cancels; D = diag(H), A the followers' a_ij)
    Above 1 the loop is unstable near zero and survives only where the decay saturates: a limit
    cycle or, where it is unstable at larger errors as well, divergence (the figures on the
    paper's graph and on a ring, and where the analysis lives: docs/results/numerics.md)."""
    h = graph.h
    d_inv = 1.0 / np.diag(h)
    a = graph.adjacency[1:, 1:]
    n = len(d_inv)
    h_d = h * d_inv[None, :]  # H D^-1
    loop = np.block([[np.eye(n) - h_d, h_d @ a], [-np.diag(d_inv), d_inv[:, None] * a]])
    return float(np.abs(np.linalg.eigvals(loop)).max())


def choose_exchange(graph) -> tuple[str, str]:
    """The observer's exchange for a graph, and why: "pipelined" where the one-sweep Jacobi
    exchange would limit-cycle or diverge (``one_sweep_loop_radius`` >= 1: rings, trees, sparse
    random graphs), else "jacobi": its loop converges, its messages carry no plan, and on the
    dense graphs where that happens the pipelined exchange's fixed Chebyshev weights do worse
    (a complete graph of 16: 3 mm left at 20 s against 0.5 mm; of 50: never settles, against
    8.6 s; benchmarks/bench_generated.py). Generated scenarios use it; a scenario file states
    its exchange, and `paper` keeps "jacobi" (its tables are the one-sweep exchange's)."""
    rho = one_sweep_loop_radius(graph)
    if rho >= 1.0:
        return "pipelined", f"the one-sweep exchange's loop has spectral radius {rho:.3f} >= 1 near zero: it would limit-cycle"
    return "jacobi", f"the one-sweep exchange's loop has spectral radius {rho:.3f} < 1: it converges"


@kernel
def pipelined_rates(delta, d_i, b_i, nb_w, nb_plan, skip, src0, src1, eta, alpha, dt_s, k, weights, r1, r2, s1, c):
    """One step of the pipelined exchange for one channel (position or velocity): the rate to
    integrate now, as (x, y, z).

    delta (3,): Delta_i now; d_i: the follower's total weight, b_i its leader weight; nb_w (n,)
    and nb_plan (n, M, 3): the neighbours' weights and published plans (their planned rates for
    steps 1..M after their last step), the neighbour ``skip`` left out of the sums (the leader;
    -1: none); src0, src1 (3,): the leader's rate now and its rate of change (v0, a0 for
    positions; a0 and its change for velocities), so that the leader's part of the source of
    step m is b_i (src0 + m dt src1); k: the steps this follower has taken; weights:
    ``ObserverExchange.weights()``. Memory, updated in place: r1, r2 (M+1, 3) this follower's
    plans of the last two steps, s1 (M+1, 3) its sources of the last step, c (3,) the heavy
    ball. After the call r1 holds this step's plan (entries 1..M: the plan to publish).

    Step m of the plan reads the memory's entries m + 1, m + 2 and M only, so each entry m
    moves on (r2 <- r1 <- the plan, s1 <- the sources) in place once step m is made. The sums
    are divided by d_i as a product with 1 / d_i: a division costs some five products, and
    this loop makes (M + 1) x 3 entries per channel each step.
    """
    M = r1.shape[0] - 1
    gamma, w_hb, beta_hb = weights[0], weights[1], weights[2]
    omega = weights[3:]
    inv_d_i = 1.0 / d_i
    decay = np.empty(M + 1)  # (14)'s mean rates over steps 0..M of one axis (finite_time_decay_plan)
    rate = np.empty(3)
    # The neighbours' planned rates summed, sum_j a_ij r_j (M, 3), a neighbour at a time (one
    # straight pass over each plan), each entry added in the neighbours' order from 0.0.
    nb_sums = np.zeros((M, 3))
    for j in range(nb_w.shape[0]):
        if j != skip:
            w = nb_w[j]
            for mm in range(M):
                for a in range(3):
                    nb_sums[mm, a] += w * nb_plan[j, mm, a]
    for a in range(3):
        decay_plan_rates(delta[a], eta[a], alpha[a], dt_s, decay)
        v0, dv0 = src0[a], src1[a]
        inn0 = 0.0  # the innovation of step 0
        for m in range(M + 1):
            s = b_i * (v0 + m * dt_s * dv0) + decay[m]  # the source of step m
            mm = m if m < M else M - 1  # the neighbours' plans hold steps 1..M: entry m + 1 is index m
            nn = min(k, M - m)  # sweeps already spent on step k + m
            nbsum = nb_sums[mm, a]
            own = r1[m + 1, a] if m < M else r1[M, a]
            if k == 0:
                s_old = s
            else:
                s_old = s1[m + 1, a] if m < M else s
            jac = (nbsum + s_old) * inv_d_i
            inn = (s - s_old) * inv_d_i
            if nn == 0:
                plan = (nbsum + s) * inv_d_i
            else:
                g = gamma * jac + (1.0 - gamma) * own
                if nn == 1:
                    plan = g + inn
                else:
                    p2 = r2[m + 2, a] if m + 2 <= M else r2[M, a]
                    plan = omega[nn] * (g - p2) + p2 + inn
            if m == 0:
                inn0 = inn
            r2[m, a] = r1[m, a]
            r1[m, a] = plan
            s1[m, a] = s
        c[a] = w_hb * inn0 + beta_hb * c[a]
        rate[a] = r1[0, a] - inn0 + c[a]
    return rate[0], rate[1], rate[2]
