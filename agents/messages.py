"""What an agent publishes to its neighbours each outer step (one schema, DESIGN.md "Zenoh").

A follower i publishes its observer estimate of the leader and its rate (DESIGN.md item 5)
and its own position, velocity and commanded acceleration (from (17)); the leader publishes its own state in the same shape,
as the estimate a follower would hold of it: p_est = x_0, p_est_rate = v_0, v_est = v_0,
v_est_rate = a_0. All ENU, SI. The wire encoding lives in bridge/.
"""
from __future__ import annotations

import math

import numpy as np

FIELDS_3 = ("p_est_m", "p_est_rate_mps", "v_est_mps", "v_est_rate_mps2", "p_m", "v_mps", "a_mps2")


def _vector(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"message field {name} must have 3 components, got shape {arr.shape}")
    x, y, z = arr.tolist()
    return x, y, z


def _field(index: int, name: str) -> property:
    def get(self) -> np.ndarray:
        return np.array(self.xyz[index])
    return property(get, doc=f"{name}: a new (3,) float array (``xyz[{index}]``).")


class EstimateMessage:
    """One publication: label, step, t_s and the vectors of FIELDS_3. Immutable.

    The vectors are held as ``xyz``, one (x, y, z) tuple of floats per name of FIELDS_3 in
    that order (what the outer loop computes with); reading a field by name (``msg.p_m``)
    gives it as a new (3,) float array. Every vector must have 3 components and every value
    must be finite, or the constructor raises a ValueError naming the field.
    """

    __slots__ = ("label", "step", "t_s", "xyz")

    label: int
    step: int  # outer step index; the initial publication is step -1
    t_s: float  # sim time the values hold at
    xyz: tuple[tuple[float, float, float], ...]

    def __init__(self, label: int, step: int, t_s: float, p_est_m, p_est_rate_mps, v_est_mps,
                 v_est_rate_mps2, p_m, v_mps, a_mps2) -> None:
        values = (p_est_m, p_est_rate_mps, v_est_mps, v_est_rate_mps2, p_m, v_mps, a_mps2)
        self._init(label, step, t_s, tuple(_vector(n, v) for n, v in zip(FIELDS_3, values)))

    @classmethod
    def from_xyz(cls, label: int, step: int, t_s: float,
                 xyz: tuple[tuple[float, float, float], ...]) -> EstimateMessage:
        """The message from vectors already in the form of ``xyz`` (7 tuples of 3 floats, in
        the order of FIELDS_3; not checked). Finiteness is checked as by the constructor."""
        msg = cls.__new__(cls)
        msg._init(label, step, t_s, xyz)
        return msg

    def _init(self, label, step, t_s, xyz) -> None:
        pe, pr, ve, vr, p, v, a = xyz
        total = sum(pe) + sum(pr) + sum(ve) + sum(vr) + sum(p) + sum(v) + sum(a)
        if not math.isfinite(total):  # NaN and inf survive the sum: one check on the hot path
            bad = [n for n, vec in zip(FIELDS_3, xyz) if not all(map(math.isfinite, vec))]
            raise ValueError(f"message field {', '.join(bad) or 'sum'} must be finite")
        if not math.isfinite(t_s):
            raise ValueError(f"message field t_s must be finite, got {t_s}")
        setattr_ = object.__setattr__
        setattr_(self, "label", label)
        setattr_(self, "step", step)
        setattr_(self, "t_s", t_s)
        setattr_(self, "xyz", xyz)

    def __setattr__(self, name, value):
        raise AttributeError(f"EstimateMessage is immutable (tried to set {name})")

    __delattr__ = __setattr__

    def __eq__(self, other):
        if not isinstance(other, EstimateMessage):
            return NotImplemented
        return (self.label, self.step, self.t_s, self.xyz) == (other.label, other.step, other.t_s, other.xyz)

    def __hash__(self) -> int:
        return hash((self.label, self.step, self.t_s, self.xyz))

    def __repr__(self) -> str:
        vectors = ", ".join(f"{n}={v}" for n, v in zip(FIELDS_3, self.xyz))
        return f"EstimateMessage(label={self.label}, step={self.step}, t_s={self.t_s}, {vectors})"

    def __reduce__(self):
        return (EstimateMessage.from_xyz, (self.label, self.step, self.t_s, self.xyz))

    p_est_m = _field(0, "p_est_m")
    p_est_rate_mps = _field(1, "p_est_rate_mps")
    v_est_mps = _field(2, "v_est_mps")
    v_est_rate_mps2 = _field(3, "v_est_rate_mps2")
    p_m = _field(4, "p_m")
    v_mps = _field(5, "v_mps")
    a_mps2 = _field(6, "a_mps2")

    def predicted(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_est, v_est, p, v) brought forward to t_s with the published rates.

        A follower integrates its estimate with one explicit-Euler step per outer step, so
        p_est + (t - t_msg) * p_est_rate is exactly what it holds at t: the one-step delay
        of the exchange then costs nothing on the estimates, only on their rates. Position
        and velocity are carried forward with the commanded acceleration: without it a
        neighbour's velocity is stale by a dt, and sig^a2 of (19) turns that small error
        into a steady formation error (~1 cm at 100 Hz on the paper scenario).
        The arrays of ``predicted_xyz``.
        """
        return tuple(np.array(vec) for vec in self.predicted_xyz(t_s))

    def predicted_xyz(self, t_s: float) -> tuple[tuple[float, float, float], ...]:
        """``predicted`` as (x, y, z) tuples of floats (the outer loop's hot path)."""
        dt = t_s - self.t_s
        h = 0.5 * dt * dt
        pe, pr, ve, vr, p, v, a = self.xyz
        return ((pe[0] + dt * pr[0], pe[1] + dt * pr[1], pe[2] + dt * pr[2]),
                (ve[0] + dt * vr[0], ve[1] + dt * vr[1], ve[2] + dt * vr[2]),
                (p[0] + dt * v[0] + h * a[0], p[1] + dt * v[1] + h * a[1], p[2] + dt * v[2] + h * a[2]),
                (v[0] + dt * a[0], v[1] + dt * a[1], v[2] + dt * a[2]))
