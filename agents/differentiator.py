"""Finite-time differentiator for the desired attitude (Remark 5 of the paper).

Choice: the third-order homogeneous finite-time-convergent differentiator in the
singular-perturbation form of Wang, Chen and Yang (IEEE TAC 52(9), 2007), which is
the family the paper's reference [43] uses, extended to three states so that it
gives both the rate and the acceleration of its input r(t):

    z1' = z2
    z2' = z3
    z3' = R^3 * ( -a1 sig^b1(z1 - r) - a2 sig^b2(z2 / R) - a3 sig^b3(z3 / R^2) )

Exponents b3 = b, b2 = b / (2 - b), b1 = b / (3 - 2 b) (Bhat and Bernstein's
homogeneous chain), with b = 0.995, and a = (1, 3, 3) so that its linear part has the
triple pole s = -R. Any b < 1 makes the error system homogeneous of negative degree, hence
finite-time stable (for b near 1); smaller b is not better here: fed sin(t) at 1 kHz, the
acceleration estimate spikes where the third derivative of r changes sign, by 0.75 at
b = 0.9, 0.29 at 0.95, 0.05 at 0.99 and 0.024 at 0.995 (the linear b = 1 gives 0.019), and
the paper scenario's settling times agree to 1e-2 s across all of them. R (bandwidth_radps, default 150 rad/s) sets the speed: the estimates lag by about
3/R (20 ms) and settle in a few 1/R, while R * dt = 0.15 at the 1 kHz inner loop keeps
the explicit-Euler update stable. R was chosen on the paper scenario: the finite-time
outer law has unbounded gain at zero error, so any lag in the attitude loop turns into a
limit cycle. With R = 40 rad/s the realistic profile circles at +-0.5 rad and 8 cm; from
R = 100 rad/s both profiles settle (6.9 s and 7.1 s) with final errors of 2-6e-4 m, and
150 rad/s halves the final error again (see README, "Choices").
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
    exponent: float = 0.995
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
    """Three-channel differentiator; ``update(r, h)`` returns (rates, accelerations)."""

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

    def update(self, r: tuple[float, float, float], h: float) -> tuple[list[float], list[float]]:
        """One explicit-Euler step of length h with input r; returns (z2, z3) before the step."""
        R = self._r
        R2, R3 = R * R, R * R * R
        a1, a2, a3, b1, b2, b3 = self._a1, self._a2, self._a3, self._b1, self._b2, self._b3
        z1, z2, z3 = self.z1, self.z2, self.z3
        rates, accels = z2[:], z3[:]
        cs = math.copysign
        for c in range(3):
            e = z1[c] - r[c]
            s2 = z2[c] / R
            s3 = z3[c] / R2
            dz3 = -R3 * (a1 * cs(abs(e) ** b1, e) + a2 * cs(abs(s2) ** b2, s2)
                         + a3 * cs(abs(s3) ** b3, s3))
            z1[c] += h * z2[c]
            z2[c] += h * z3[c]
            z3[c] += h * dz3
        return rates, accels
