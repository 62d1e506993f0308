"""What an agent publishes to its neighbours each outer step (one schema, docs/design/zenoh.md).

A follower i publishes its observer estimate of the leader and its rate (docs/design/departures.md)
and its own position, velocity and commanded acceleration (from (17)); the leader publishes its own state in the same shape,
as the estimate a follower would hold of it: p_est = x_0, p_est_rate = v_0, v_est = v_0,
v_est_rate = a_0. All ENU, SI. The wire encoding lives in bridge/.
"""
from __future__ import annotations

import math

import numpy as np

FIELDS_3 = ("p_est_m", "p_est_rate_mps", "v_est_mps", "v_est_rate_mps2", "p_m", "v_mps", "a_mps2")
# Where each vector starts in ``flat`` (x, y, z follow): the compiled outer loop reads by these.
M_P_EST, M_P_EST_RATE, M_V_EST, M_V_EST_RATE, M_P, M_V, M_A = (3 * k for k in range(len(FIELDS_3)))
FLAT_SIZE = 3 * len(FIELDS_3)  # the floats of ``flat``
ROW_SIZE = 1 + FLAT_SIZE  # ``row``: t_s, then ``flat``
# Each vector of ``flat`` as a slice (``flat[P_SLICE]`` is p_m), for the arrays and tuples that
# hold messages' values in this layout; PV_SLICE: p_m and v_mps together (6 floats).
P_EST_SLICE, P_EST_RATE_SLICE, V_EST_SLICE, V_EST_RATE_SLICE, P_SLICE, V_SLICE, A_SLICE = (
    slice(m, m + 3) for m in (M_P_EST, M_P_EST_RATE, M_V_EST, M_V_EST_RATE, M_P, M_V, M_A))
PV_SLICE = slice(M_P, M_V + 3)


def _vector(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"message field {name} must have 3 components, got shape {arr.shape}")
    x, y, z = arr.tolist()
    return x, y, z


def _field(index: int, name: str) -> property:
    def get(self) -> np.ndarray:
        return np.array(self.flat[3 * index:3 * index + 3])
    return property(get, doc=f"{name}: a new (3,) float array (``xyz[{index}]``).")


class EstimateMessage:
    """One publication: label, step, t_s and the vectors of FIELDS_3. Immutable.

    The vectors are held as ``flat``, one tuple of FLAT_SIZE (21) floats (the vectors of FIELDS_3 in
    that order, x, y, z each: what the compiled outer loop and the wire payload take);
    ``xyz`` gives them as one (x, y, z) tuple per name, and reading a field by name
    (``msg.p_m``) as a new (3,) float array. Every vector must have 3 components and every
    value must be finite, or the constructor raises a ValueError naming the field.
    """

    __slots__ = ("_row", "flat", "label", "plan", "step", "t_s")

    label: int
    step: int  # outer step index; the initial publication is step -1
    t_s: float  # sim time the values hold at
    flat: tuple[float, ...]  # FLAT_SIZE floats: FIELDS_3 in order, 3 each
    plan: tuple[float, ...]  # the sender's payload (``payload``): the pipelined exchange's planned rates
    # (agents/observer.py) for the paper's follower, a user controller's own values, or ()

    def __init__(self, label: int, step: int, t_s: float, p_est_m, p_est_rate_mps, v_est_mps,
                 v_est_rate_mps2, p_m, v_mps, a_mps2, plan=()) -> None:
        values = (p_est_m, p_est_rate_mps, v_est_mps, v_est_rate_mps2, p_m, v_mps, a_mps2)
        flat = ()
        for n, v in zip(FIELDS_3, values):
            flat += _vector(n, v)
        self._init(label, step, t_s, flat, tuple(float(x) for x in plan))

    @classmethod
    def from_xyz(cls, label: int, step: int, t_s: float,
                 xyz: tuple[tuple[float, float, float], ...]) -> EstimateMessage:
        """The message from vectors already in the form of ``xyz`` (7 tuples of 3 floats, in
        the order of FIELDS_3; not checked). Finiteness is checked as by the constructor."""
        pe, pr, ve, vr, p, v, a = xyz
        return cls.from_flat(label, step, t_s, (*pe, *pr, *ve, *vr, *p, *v, *a))

    @classmethod
    def from_flat(cls, label: int, step: int, t_s: float, flat: tuple[float, ...],
                  row: np.ndarray | None = None, plan: tuple[float, ...] = ()) -> EstimateMessage:
        """The message from a tuple of FLAT_SIZE Python floats in the order of ``flat`` (the length is
        checked, the types are not). Finiteness is checked as by the constructor. row: the
        same values as ``row`` holds them, if the caller has them so (not checked); plan: a
        tuple of floats, the pipelined exchange's planned rates."""
        if len(flat) != FLAT_SIZE:
            raise ValueError(f"message needs {FLAT_SIZE} values ({len(FIELDS_3)} fields of 3), got {len(flat)}")
        msg = cls.__new__(cls)
        msg._init(label, step, t_s, flat, plan)
        object.__setattr__(msg, "_row", row)
        return msg

    def _init(self, label, step, t_s, flat, plan=()) -> None:
        if not math.isfinite(sum(flat)):  # NaN and inf survive the sum: one check on the hot path
            bad = [n for k, n in enumerate(FIELDS_3) if not all(map(math.isfinite, flat[3 * k:3 * k + 3]))]
            raise ValueError(f"message field {', '.join(bad) or 'sum'} must be finite")
        if plan and not math.isfinite(sum(plan)):
            raise ValueError("message field plan must be finite")
        if not math.isfinite(t_s):
            raise ValueError(f"message field t_s must be finite, got {t_s}")
        setattr_ = object.__setattr__
        setattr_(self, "label", label)
        setattr_(self, "step", step)
        setattr_(self, "t_s", t_s)
        setattr_(self, "flat", flat)
        setattr_(self, "plan", plan)
        setattr_(self, "_row", None)

    @property
    def row(self) -> np.ndarray:
        """(t_s, *flat) as a read-only float array of ROW_SIZE: what the compiled outer loop reads."""
        row = self._row
        if row is None:
            row = np.array((self.t_s, *self.flat))
            row.flags.writeable = False
            object.__setattr__(self, "_row", row)
        return row

    def row_values(self):
        """``row``'s values for assignment into an array: the row if it was made, else the tuple
        (t_s, *flat). Filling the compiled loop's inbox from the tuple is cheaper than making the
        read-only row first (a received message's row is read once, by that assignment)."""
        row = self._row
        return (self.t_s, *self.flat) if row is None else row

    @property
    def payload(self) -> tuple[float, ...]:
        """The sender's own values beyond the vectors (the controller interface,
        agents/controller.py): the paper's follower carries its pipelined plan here (``plan``)."""
        return self.plan

    @property
    def xyz(self) -> tuple[tuple[float, float, float], ...]:
        """The vectors as one (x, y, z) tuple of floats per name of FIELDS_3, in that order."""
        f = self.flat
        return tuple(f[i:i + 3] for i in range(0, FLAT_SIZE, 3))

    def __setattr__(self, name, value):
        raise AttributeError(f"EstimateMessage is immutable (tried to set {name})")

    __delattr__ = __setattr__

    def __eq__(self, other):
        if not isinstance(other, EstimateMessage):
            return NotImplemented
        return ((self.label, self.step, self.t_s, self.flat, self.plan)
                == (other.label, other.step, other.t_s, other.flat, other.plan))

    def __hash__(self) -> int:
        return hash((self.label, self.step, self.t_s, self.flat, self.plan))

    def __repr__(self) -> str:
        vectors = ", ".join(f"{n}={v}" for n, v in zip(FIELDS_3, self.xyz))
        return f"EstimateMessage(label={self.label}, step={self.step}, t_s={self.t_s}, {vectors})"

    def __reduce__(self):
        return (EstimateMessage.from_flat, (self.label, self.step, self.t_s, self.flat, None, self.plan))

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
        into a steady formation error (docs/results/numerics.md).
        The arrays of ``predicted_xyz``; the compiled outer loop does the same arithmetic
        (agents/follower_kernel.py, ``outer_step_kernel``).
        """
        return tuple(np.array(vec) for vec in self.predicted_xyz(t_s))

    def predicted_xyz(self, t_s: float) -> tuple[tuple[float, float, float], ...]:
        """``predicted`` as (x, y, z) tuples of floats."""
        dt = t_s - self.t_s
        h = 0.5 * dt * dt
        pe, pr, ve, vr, p, v, a = self.xyz
        return ((pe[0] + dt * pr[0], pe[1] + dt * pr[1], pe[2] + dt * pr[2]),
                (ve[0] + dt * vr[0], ve[1] + dt * vr[1], ve[2] + dt * vr[2]),
                (p[0] + dt * v[0] + h * a[0], p[1] + dt * v[1] + h * a[1], p[2] + dt * v[2] + h * a[2]),
                (v[0] + dt * a[0], v[1] + dt * a[1], v[2] + dt * a[2]))
