"""Finite-time differentiator for the desired attitude (Remark 5 of the paper).

Choice: the third-order homogeneous finite-time-convergent differentiator in the
singular-perturbation form of Wang, Chen and Yang (IEEE TAC 52(9), 2007), which is
the family the paper's reference [43] uses, extended to three states so that it
gives both the rate and the acceleration of its input r(t):

    z1' = z2
    z2' = z3
    z3' = R^3 * ( -a1 sig^b1(z1 - r) - a2 sig^b2(z2 / R) - a3 sig^b3(z3 / R^2) )

Exponents b3 = b, b2 = b / (2 - b), b1 = b / (3 - 2 b) (Bhat and Bernstein's
homogeneous chain), with b = 0.9, and a = (1, 3, 3) so that its linear part has the
triple pole s = -R. b was chosen on the closed loop of the paper scenario, the largest b
that settles without a limit cycle; its price is a spike of the acceleration estimate where
the input's third derivative changes sign (the figures: docs/results/numerics.md).
Why not exact derivatives: the inner loop gets only the setpoint (an attitude
quaternion over MAVLink), exactly as PX4 does, so it must differentiate.

Each instance differentiates three channels (theta, psi, phi) at once, in plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DifferentiatorParams:
    bandwidth_radps: float = 150.0
    exponent: float = 0.9
    gains: tuple[float, float, float] = (1.0, 3.0, 3.0)

    def __post_init__(self) -> None:
        if not (self.bandwidth_radps > 0.0 and math.isfinite(self.bandwidth_radps)):
            raise ValueError(f"differentiator bandwidth_radps must be positive, got {self.bandwidth_radps}")
        if not 0.5 < self.exponent <= 1.0:
            raise ValueError(f"differentiator exponent must be in (0.5, 1], got {self.exponent}")
        if len(self.gains) != 3 or min(self.gains) <= 0.0:
            raise ValueError(f"differentiator gains must be 3 positive numbers, got {self.gains}")

    @property
    def exponents(self) -> tuple[float, float, float]:
        b = self.exponent
        return (b / (3.0 - 2.0 * b), b / (2.0 - b), b)


class FiniteTimeDifferentiator:
    """Three-channel differentiator; ``update(r, h)`` returns (rates, accelerations).

    ``update`` is written out in scalars, channel by channel, because it runs once per
    inner step per vehicle; ``sim.inner_loop.InnerLoop.advance`` inlines the same
    arithmetic (same operations in the same order) and reads ``constants`` once.
    sig^b(x) = |x|^b sign(x) is spelled ``x ** b`` for x > 0, ``-((-x) ** b)`` for x < 0
    and ``copysign(abs(x) ** b, x)`` otherwise (zero, NaN): bit for bit the copysign
    form, without its two calls in the common case.
    """

    __slots__ = ("_r", "_a1", "_a2", "_a3", "_b1", "_b2", "_b3", "z1", "z2", "z3")

    def __init__(self, params: DifferentiatorParams, initial: tuple[float, float, float]) -> None:
        self._r = params.bandwidth_radps
        self._a1, self._a2, self._a3 = params.gains
        self._b1, self._b2, self._b3 = params.exponents
        self.z1 = list(map(float, initial))
        self.z2 = [0.0, 0.0, 0.0]
        self.z3 = [0.0, 0.0, 0.0]

    def reset(self, value: tuple[float, float, float]) -> None:
        self.z1 = list(map(float, value))
        self.z2 = [0.0, 0.0, 0.0]
        self.z3 = [0.0, 0.0, 0.0]

    @property
    def constants(self) -> tuple[float, ...]:
        """(R, R^2, -R^3, a1, a2, a3, b1, b2, b3), as ``update`` uses them."""
        R = self._r
        return (R, R * R, -(R * R * R), self._a1, self._a2, self._a3, self._b1, self._b2, self._b3)

    def update(self, r: tuple[float, float, float], h: float) -> tuple[list[float], list[float]]:
        """One explicit-Euler step of length h with input r; returns (z2, z3) before the step."""
        R, R2, nR3, a1, a2, a3, b1, b2, b3 = self.constants
        cs = math.copysign
        z1, z2, z3 = self.z1, self.z2, self.z3
        rates, accels = z2[:], z3[:]
        for c in range(3):
            e = z1[c] - r[c]
            s2 = z2[c] / R
            s3 = z3[c] / R2
            # z3' = -R^3 (a1 sig^b1(z1 - r) + a2 sig^b2(z2 / R) + a3 sig^b3(z3 / R^2))
            dz3 = nR3 * (a1 * (e ** b1 if e > 0.0 else -((-e) ** b1) if e < 0.0 else cs(abs(e) ** b1, e))
                         + a2 * (s2 ** b2 if s2 > 0.0 else -((-s2) ** b2) if s2 < 0.0 else cs(abs(s2) ** b2, s2))
                         + a3 * (s3 ** b3 if s3 > 0.0 else -((-s3) ** b3) if s3 < 0.0 else cs(abs(s3) ** b3, s3)))
            z1[c] += h * z2[c]  # z1' = z2
            z2[c] += h * z3[c]  # z2' = z3
            z3[c] += h * dz3
        return rates, accels
