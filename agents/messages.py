"""What an agent publishes to its neighbours each outer step (one schema, DESIGN.md "Zenoh").

A follower i publishes its observer estimate of the leader and its rate (DESIGN.md item 5)
and its own position, velocity and commanded acceleration (from (17)); the leader publishes its own state in the same shape,
as the estimate a follower would hold of it: p_est = x_0, p_est_rate = v_0, v_est = v_0,
v_est_rate = a_0. All ENU, SI. The wire encoding lives in bridge/.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FIELDS_3 = ("p_est_m", "p_est_rate_mps", "v_est_mps", "v_est_rate_mps2", "p_m", "v_mps", "a_mps2")


@dataclass(frozen=True)
class EstimateMessage:
    label: int
    step: int  # outer step index; the initial publication is step -1
    t_s: float  # sim time the values hold at
    p_est_m: np.ndarray
    p_est_rate_mps: np.ndarray
    v_est_mps: np.ndarray
    v_est_rate_mps2: np.ndarray
    p_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray

    def __post_init__(self) -> None:
        total = 0.0
        for name in FIELDS_3:
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (3,):
                raise ValueError(f"message field {name} must have 3 components, got shape {arr.shape}")
            object.__setattr__(self, name, arr)
            total += arr[0] + arr[1] + arr[2]
        if not math.isfinite(total):  # NaN and inf survive the sum: one check on the hot path
            bad = [n for n in FIELDS_3 if not np.all(np.isfinite(getattr(self, n)))]
            raise ValueError(f"message field {', '.join(bad) or 'sum'} must be finite")
        if not math.isfinite(self.t_s):
            raise ValueError(f"message field t_s must be finite, got {self.t_s}")

    def predicted(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_est, v_est, p, v) brought forward to t_s with the published rates.

        A follower integrates its estimate with one explicit-Euler step per outer step, so
        p_est + (t - t_msg) * p_est_rate is exactly what it holds at t: the one-step delay
        of the exchange then costs nothing on the estimates, only on their rates. Position
        and velocity are carried forward with the commanded acceleration: without it a
        neighbour's velocity is stale by a dt, and sig^a2 of (19) turns that small error
        into a steady formation error (~1 cm at 100 Hz on the paper scenario).
        """
        dt = t_s - self.t_s
        return (self.p_est_m + dt * self.p_est_rate_mps, self.v_est_mps + dt * self.v_est_rate_mps2,
                self.p_m + dt * self.v_mps + 0.5 * dt * dt * self.a_mps2, self.v_mps + dt * self.a_mps2)
