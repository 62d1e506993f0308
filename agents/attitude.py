"""Finite-time attitude law (36)-(38), per vehicle.

    tau_theta = k3 sig^a3(theta_d - theta) + k4 sig^a4(theta_d' - theta') + theta_d'' + c_theta theta'
    (same for psi and phi), c = (k_theta l_theta / J_theta, k_psi / J_psi, k_phi l_phi / J_phi)
    M = J tau                                                        (35)

Closed with the plant (35) this gives the error system (40). The angle error is taken
modulo 2 pi (wrapped), so a yaw error never goes the long way round. theta_d' and
theta_d'' come from the finite-time differentiator (Remark 5), or theta_d' from a
body-rate feed-forward when the setpoint carries one.

Pure: floats in, floats out; the inner loop calls it at every step (1 kHz).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from agents.differentiator import DifferentiatorParams, FiniteTimeDifferentiator
from agents.finite_time import finite_time_exponent


@dataclass(frozen=True)
class AttitudeGains:
    """k_{i,3}, k_{i,4} > 0 and 0 < alpha_{i,3} < 1 of (36)-(38); alpha_4 = 2 a3 / (1 + a3)."""

    k3: float = 10.0
    k4: float = 10.0
    alpha3: float = 0.7

    def __post_init__(self) -> None:
        if not (self.k3 > 0 and self.k4 > 0):
            raise ValueError(f"attitude gains k3, k4 must be positive, got {self.k3}, {self.k4}")
        if not 0.0 < self.alpha3 < 1.0:
            raise ValueError(f"attitude exponent alpha3 must be in (0, 1), got {self.alpha3}")

    @property
    def alpha4(self) -> float:
        return finite_time_exponent(self.alpha3)


class AttitudeController:
    """(36)-(38) plus the differentiator of the desired triple; one instance per vehicle."""

    __slots__ = ("_k3", "_k4", "_a3", "_a4", "_damping", "_inertia", "_diff", "target", "rate_ff")

    def __init__(self, gains: AttitudeGains, damping_per_s: tuple[float, float, float],
                 inertia_kgm2: tuple[float, float, float], diff: DifferentiatorParams,
                 initial_att_rad: tuple[float, float, float]) -> None:
        self._k3, self._k4, self._a3, self._a4 = gains.k3, gains.k4, gains.alpha3, gains.alpha4
        self._damping = tuple(damping_per_s)
        self._inertia = tuple(inertia_kgm2)
        self._diff = FiniteTimeDifferentiator(diff, tuple(initial_att_rad))
        self.target = [float(a) for a in initial_att_rad]  # (theta_d, psi_d, phi_d)
        self.rate_ff: list[float] | None = None

    def set_target(self, att_d_rad, rate_ff_radps=None) -> None:
        """New desired triple (already on its continuous branch), optional Euler-rate feed-forward."""
        self.target = [float(a) for a in att_d_rad]
        self.rate_ff = None if rate_ff_radps is None else [float(w) for w in rate_ff_radps]

    @property
    def differentiator(self) -> FiniteTimeDifferentiator:
        """The differentiator of the desired triple (its state z1, z2, z3 is live)."""
        return self._diff

    @property
    def constants(self) -> tuple[float, ...]:
        """(k3, k4, alpha3, alpha4, c_theta, c_psi, c_phi, J_theta, J_psi, J_phi), as ``moments`` uses them."""
        return (self._k3, self._k4, self._a3, self._a4) + self._damping + self._inertia

    def moments(self, att_rad, att_rate_radps, h: float) -> tuple[float, float, float]:
        """(M_theta, M_psi, M_phi) in N m for the current state; advances the differentiator by h.

        Per channel, with sig^a(x) = |x|^a sign(x) spelled out as in the differentiator
        (bit for bit the copysign form); ``InnerLoop.advance`` inlines the same arithmetic.
        """
        rate_d, accel_d = self._diff.update(self.target, h)
        if self.rate_ff is not None:
            rate_d = self.rate_ff
        k3, k4, a3, a4 = self._k3, self._k4, self._a3, self._a4
        cs, pi, tau = math.copysign, math.pi, 2.0 * math.pi
        target, damping, inertia = self.target, self._damping, self._inertia
        out = []
        for c in range(3):
            e = (target[c] - att_rad[c] + pi) % tau - pi  # (39), wrapped
            de = rate_d[c] - att_rate_radps[c]
            torque = (k3 * (e ** a3 if e > 0.0 else -((-e) ** a3) if e < 0.0 else cs(abs(e) ** a3, e))
                      + k4 * (de ** a4 if de > 0.0 else -((-de) ** a4) if de < 0.0 else cs(abs(de) ** a4, de))
                      + accel_d[c] + damping[c] * att_rate_radps[c])  # (36)-(38)
            out.append(inertia[c] * torque)  # M = J tau, (35)
        return out[0], out[1], out[2]
