"""The offboard attitude setpoints of one vehicle: the checks an incoming setpoint must pass,
and the stream of accepted ones (the last setpoint, how many came without a gap, since when).

Pure: no sockets, no clocks; the sim time of each setpoint is given. A setpoint comes in the
wire frames (quaternion NED->FRD, normalized thrust 0..1, FRD body rates) and is kept as the
target the inner loop holds (``AttitudeTarget``: the paper's (theta, psi, phi), thrust in N,
Euler-rate feed-forward). What the stream allows (OFFBOARD engagement, offboard loss) is
sim/modes.py's rule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from agents.frames import euler_from_quaternion_ned_frd_xyz, euler_rates_from_body_rates_flu, rates_flu_from_frd

QUATERNION_ZERO_NORM = 1e-6  # a quaternion shorter than this has no direction
QUATERNION_UNIT_TOLERANCE = 1e-3  # |norm - 1| allowed of a unit quaternion
PITCH_SINGULAR_COS = 1e-3  # |cos theta| below: pitch +-90 deg, where body rates have no Euler rates


@dataclass(frozen=True)
class AttitudeTarget:
    """The target the inner loop holds: paper triple, thrust in N, optional Euler-rate FF."""

    att_rad: tuple[float, float, float]
    thrust_n: float
    rate_ff_radps: tuple[float, float, float] | None


def check_attitude_setpoint(q_ned_frd, thrust_norm: float | None, body_rate_frd_radps,
                            previous: AttitudeTarget | None, previous_q, previous_thrust_norm: float,
                            att_ref_rad, hover_thrust_norm: float):
    """The setpoint as (att_rad, q_ned_frd, thrust_norm, rate_ff_radps), or why it is refused.

    q_ned_frd None: keep the previous attitude (thrust-only); thrust_norm None: keep the
    previous thrust (hover_thrust_norm if none); body_rate_frd_radps: optional feed-forward,
    converted to the paper's Euler rates. A rate-only setpoint (no attitude, rates given) is
    not supported: the inner loop is the attitude law (36)-(38). The Euler angles are taken
    nearest ``att_ref_rad`` (the previous setpoint's, else the inner loop's target).
    """
    if q_ned_frd is None:
        if body_rate_frd_radps is not None:
            return "rate-only setpoint unsupported"
        if previous is None:
            return "thrust-only setpoint before any attitude"
        att, q = previous.att_rad, previous_q
    else:
        # On every setpoint: map() and the tuple form of the decoding, not generators and
        # arrays (the same floats, the same checks in the same order).
        try:
            q = tuple(map(float, q_ned_frd))
        except (TypeError, ValueError):
            return "malformed quaternion"
        if len(q) != 4 or not all(map(math.isfinite, q)):
            return "non-finite quaternion"
        w, x, y, z = q
        norm = math.sqrt(sum((w * w, x * x, y * y, z * z)))
        if norm < QUATERNION_ZERO_NORM:
            return "zero quaternion"
        if abs(norm - 1.0) > QUATERNION_UNIT_TOLERANCE:
            return "non-unit quaternion"
        att = euler_from_quaternion_ned_frd_xyz(q, previous.att_rad if previous is not None else att_ref_rad)
    if thrust_norm is None:
        tn = previous_thrust_norm if previous is not None else hover_thrust_norm
    else:
        tn = float(thrust_norm)
        if not math.isfinite(tn):
            return "non-finite thrust"
        if not 0.0 <= tn <= 1.0:
            return "thrust outside 0..1"
    ff = None
    if body_rate_frd_radps is not None:
        try:
            w = [float(v) for v in body_rate_frd_radps]
        except (TypeError, ValueError):
            return "malformed body rates"
        if len(w) != 3 or not all(math.isfinite(v) for v in w):
            return "non-finite body rates"
        if abs(math.cos(att[0])) < PITCH_SINGULAR_COS:
            return "body-rate feed-forward at pitch +-90 deg"
        ff = tuple(float(v) for v in euler_rates_from_body_rates_flu(att, rates_flu_from_frd(w)))
    return att, q, tn, ff


class SetpointStream:
    """The accepted offboard setpoints: the last attitude one, and the stream all kinds make
    (``note``; a gap over the loss timeout starts a new stream).

    thrust_full_scale_n: thrust in N of normalized thrust 1.0; hover_thrust_norm: the thrust
    a setpoint without one starts from (MPC_THR_HOVER, read-only).
    """

    def __init__(self, thrust_full_scale_n: float, hover_thrust_norm: float) -> None:
        self._full_scale_n = thrust_full_scale_n
        self._hover_norm = hover_thrust_norm
        self.target: AttitudeTarget | None = None  # the last accepted setpoint
        self.q_ned_frd: tuple[float, float, float, float] | None = None  # ... as it came
        self.thrust_norm = 0.0
        self.last_s = -math.inf  # sim time of the last accepted setpoint
        self.count = 0  # setpoints of the current stream
        self.since_s = math.inf  # sim time the current stream started
        self.accepted = 0  # every setpoint accepted

    def offer(self, q_ned_frd, thrust_norm, body_rate_frd_radps, t_s: float, loss_t_s: float,
              att_ref_rad) -> str | None:
        """Check a setpoint (check_attitude_setpoint) and keep it; None if accepted, else the
        reason (the stream is unchanged)."""
        checked = check_attitude_setpoint(q_ned_frd, thrust_norm, body_rate_frd_radps, self.target,
                                          self.q_ned_frd, self.thrust_norm, att_ref_rad, self._hover_norm)
        if isinstance(checked, str):
            return checked
        att, q, tn, ff = checked
        self.target = AttitudeTarget(att, tn * self._full_scale_n, ff)
        self.q_ned_frd, self.thrust_norm = q, tn
        self.note(t_s, loss_t_s)
        return None

    def note(self, t_s: float, loss_t_s: float) -> None:
        """An offboard setpoint of any kind (attitude, position target) was accepted at t_s."""
        if t_s - self.last_s <= loss_t_s:
            self.count += 1
        else:  # a new stream starts
            self.count, self.since_s = 1, t_s
        self.last_s = t_s
        self.accepted += 1

    def lost(self, t_s: float, loss_t_s: float) -> bool:
        """No setpoint for longer than loss_t_s (COM_OF_LOSS_T) at sim time t_s."""
        return t_s - self.last_s > loss_t_s
