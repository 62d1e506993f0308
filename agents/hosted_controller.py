"""The host of a user's controller (agents/controller.py is the interface it is written to):
``HostedController`` builds each step's message, applies the shared (34) (agents/thrust_attitude.py)
to an ``Acceleration``, turns a ``Velocity`` or ``Position`` into a ``TargetOutput`` (the
``PositionTarget`` the autopilot's position controller flies: bridge/nodes/agent.py sends it as
SET_POSITION_TARGET_LOCAL_NED, sim/reference.py flies it itself), holds the vehicle when no
neighbour is trusted, and turns whatever goes wrong in the user's code into ``ControllerError``.
sim/controllers.py builds one for every vehicle whose ``[controller]`` entry names a user's class."""
from __future__ import annotations

import math
import traceback
from dataclasses import dataclass

import numpy as np

from agents.controller import (PAYLOAD_VALUE_MAX, Acceleration, AttitudeThrust, ControllerContext,
                               ControllerError, Position, Velocity)
from agents.finite_time import sig_scalar
from agents.follower import OuterOutput
from agents.follower_kernel import commanded_acceleration_xyz
from agents.frames import rotation_from_euler
from agents.messages import EstimateMessage
from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz, limit_constants


NAN = math.nan
NO_VECTOR = (NAN, NAN, NAN)
OUTPUTS = (Acceleration, AttitudeThrust, Velocity, Position)
TARGET_VALUE_MAX = 1e7  # |m|, |m/s| of a Velocity or Position: beyond any flight, well within float32 on the wire


@dataclass(frozen=True)
class PositionTarget:
    """What a ``Velocity`` or ``Position`` asks of the autopilot's position controller, in the
    swarm's frame (ENU, m, m/s; NaN where not commanded) at the paper's yaw psi (rad)."""

    p_enu_m: tuple[float, float, float] = NO_VECTOR
    v_enu_mps: tuple[float, float, float] = NO_VECTOR
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class TargetOutput(OuterOutput):
    """An outer step whose setpoint is a ``PositionTarget`` (``target``): the thrust and attitude
    are the autopilot's position controller's, NaN here (the agent logs them so)."""

    target: PositionTarget = PositionTarget()


def _vector3(value, what: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise ValueError(f"{what} must be 3 numbers, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    x, y, z = arr.tolist()
    return x, y, z


def _bounded(value, what: str) -> tuple[float, float, float]:
    """``_vector3`` within +-TARGET_VALUE_MAX (a position target travels as float32)."""
    xyz = _vector3(value, what)
    if max(map(abs, xyz)) > TARGET_VALUE_MAX:
        raise ValueError(f"{what} must be within +-{TARGET_VALUE_MAX:g}, got {list(xyz)}")
    return xyz


class HostedController:
    """A user's controller behind ``Controller``: builds its messages, applies the shared (34),
    holds when no neighbour is trusted, and turns whatever goes wrong into ``ControllerError``.

    ``name``: how errors name the class (its MODULE:CLASS)."""

    def __init__(self, cls, ctx: ControllerContext, name: str) -> None:
        self.name = name
        self.ctx = ctx
        self.label = ctx.label
        try:
            self.controller = cls(ctx)
        except Exception as exc:
            raise ControllerError(ctx.label, None, None, name, f"the constructor raised {type(exc).__name__}: {exc}",
                                  traceback.format_exc()) from exc
        graph = tuple(sorted(ctx.neighbours))
        own = getattr(self.controller, "neighbour_labels", graph)
        try:
            self.neighbour_labels = tuple(sorted(int(j) for j in own))
        except (TypeError, ValueError):
            raise ControllerError(ctx.label, None, None, name, f"neighbour_labels must be labels, got {own!r}") from None
        if not self.neighbour_labels or not set(self.neighbour_labels) <= set(graph):
            raise ControllerError(ctx.label, None, None, name, f"neighbour_labels {list(self.neighbour_labels)} must "
                                  f"be a non-empty subset of the graph's neighbours {list(graph)}")
        self.payload_size = int(getattr(self.controller, "payload_size", 0))
        m = ctx.model
        self._mass, self._g, self._drag = m.mass_kg, m.gravity_mps2, m.drag_per_s
        self._limits = limit_constants(ctx.profile, m.gravity_mps2)
        self._offset = tuple(float(c) for c in ctx.offset_m)
        self._hold_p: tuple[float, float, float] | None = None
        self.holding = False

    # -- the Controller interface ------------------------------------------------------------
    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        p, v = _vector3(p_m, "position"), _vector3(v_mps, "velocity")
        fn = getattr(self.controller, "initial_payload", None)
        if fn is None:
            payload = (0.0,) * self.payload_size
        else:
            payload = self._call(-1, t_s, "initial_payload", fn, t_s, np.array(p), np.array(v))
            payload = self._payload(-1, t_s, payload)
        return self._message(-1, t_s, p, v, (0.0, 0.0, 0.0), None, payload)

    def outer_step(self, k: int, t_s: float, p_m, v_mps, att_rad, inbox: dict) -> OuterOutput:
        p, v, att = np.array(p_m, dtype=float), np.array(v_mps, dtype=float), np.array(att_rad, dtype=float)
        for arr in (p, v, att):
            arr.flags.writeable = False
        inbox = {j: inbox[j] for j in self.neighbour_labels if j in inbox}  # (the reference passes everyone's)
        if not inbox:  # docs/design/faults-network.md: no neighbour trusted, hold where the vehicle is
            return self._hold(k, t_s, p, v, att)
        self.holding, self._hold_p = False, None
        result = self._call(k, t_s, "outer_step", self.controller.outer_step, k, t_s, p, v, att, inbox)
        return self._output(k, t_s, p, v, att, result)

    def set_estimate(self, p_est_m, v_est_mps, t_s: float) -> None:
        """A replacement joining mid-run: a user's controller starts afresh (nothing to set)."""

    # -- helpers -----------------------------------------------------------------------------
    def _call(self, k, t_s, method, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            raise ControllerError(self.label, k, t_s, self.name, f"{method} raised {type(exc).__name__}: {exc}",
                                  traceback.format_exc()) from exc

    def _payload(self, k, t_s, payload) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in payload)
        except (TypeError, ValueError):
            raise ControllerError(self.label, k, t_s, self.name, f"payload must be a sequence of numbers, "
                                  f"got {payload!r}") from None
        if len(values) != self.payload_size:
            raise ControllerError(self.label, k, t_s, self.name, f"payload has {len(values)} values, payload_size "
                                  f"says {self.payload_size}")
        if not all(math.isfinite(x) and abs(x) <= PAYLOAD_VALUE_MAX for x in values):
            raise ControllerError(self.label, k, t_s, self.name, f"payload values must be finite and within "
                                  f"+-{PAYLOAD_VALUE_MAX:g}, got {list(values)}")
        return values

    def _output(self, k, t_s, p, v, att, result) -> OuterOutput:
        if isinstance(result, OuterOutput):
            return result
        if not isinstance(result, OUTPUTS):
            raise ControllerError(self.label, k, t_s, self.name, "outer_step must return Acceleration, "
                                  f"AttitudeThrust, Velocity, Position or OuterOutput, got {type(result).__name__}: "
                                  f"{result!r}")
        try:
            estimate = None
            if result.leader_estimate is not None:
                if len(result.leader_estimate) != 4:
                    raise ValueError("leader_estimate must be 4 vectors (p_est, p_est_rate, v_est, v_est_rate)")
                estimate = tuple(_vector3(x, f"leader_estimate[{i}]") for i, x in enumerate(result.leader_estimate))
            if isinstance(result, (Velocity, Position)):
                target = self._target(result)
            elif isinstance(result, Acceleration):
                a = _vector3(result.a_mps2, "a_mps2")
                out = self._from_acceleration(a, p, v, att)
            else:
                att_d = _vector3(result.att_d_rad, "att_d_rad")
                thrust = float(result.thrust_n)
                if not (math.isfinite(thrust) and thrust >= 0.0):
                    raise ValueError(f"thrust_n must be finite and >= 0, got {result.thrust_n!r}")
                out = self._from_attitude(att_d, thrust, v)
        except (TypeError, ValueError) as exc:
            raise ControllerError(self.label, k, t_s, self.name, f"outer_step returned {result!r}: {exc}") from None
        payload = self._payload(k, t_s, result.payload)
        if isinstance(result, (Velocity, Position)):
            msg = self._message(k, t_s, tuple(p.tolist()), tuple(v.tolist()), (0.0, 0.0, 0.0), estimate, payload)
            return TargetOutput(NAN, np.full(3, NAN), msg, np.full(3, NAN), False, target)
        thrust_n, att_d_rad, u, accel, saturated = out
        msg = self._message(k, t_s, tuple(p.tolist()), tuple(v.tolist()), accel, estimate, payload)
        return OuterOutput(thrust_n, att_d_rad, msg, u, saturated)

    def _target(self, result) -> PositionTarget:
        """The PositionTarget of a Velocity or a Position (yaw None: psi_d)."""
        yaw = self.ctx.yaw_d_rad if result.yaw_rad is None else float(result.yaw_rad)
        if not math.isfinite(yaw):
            raise ValueError(f"yaw_rad must be finite, got {result.yaw_rad!r}")
        if isinstance(result, Velocity):
            return PositionTarget(v_enu_mps=_bounded(result.v_mps, "v_mps"), yaw_rad=yaw)
        v_ff = NO_VECTOR if result.v_mps is None else _bounded(result.v_mps, "v_mps")
        return PositionTarget(p_enu_m=_bounded(result.p_m, "p_m"), v_enu_mps=v_ff, yaw_rad=yaw)

    def _from_acceleration(self, a, p, v, att):
        """u = a + (k/m) v + g e_z, the limits, (34)."""
        vx, vy, vz = v.tolist()
        kx, ky, kz = self._drag
        u = (a[0] + kx * vx, a[1] + ky * vy, a[2] + kz * vz + self._g)
        ux, uy, uz, saturated = limit_command_xyz(*u, *self._limits)
        thrust_n, theta, psi, phi = desired_thrust_attitude_xyz(ux, uy, uz, self.ctx.yaw_d_rad, self._mass,
                                                                float(att[1]))
        accel = commanded_acceleration_xyz(ux, uy, uz, vx, vy, vz, kx, ky, kz, self._g)
        return thrust_n, np.array([theta, psi, phi]), np.array(u), accel, saturated

    def _from_attitude(self, att_d, thrust_n, v):
        """The acceleration the setpoint gives by the model: (T/m) R e_z - (k/m) v - g e_z (17)."""
        u = rotation_from_euler(att_d)[:, 2] * (thrust_n / self._mass)
        vx, vy, vz = v.tolist()
        kx, ky, kz = self._drag
        accel = commanded_acceleration_xyz(u[0], u[1], u[2], vx, vy, vz, kx, ky, kz, self._g)
        return thrust_n, np.array(att_d), u, accel, False

    def _hold(self, k, t_s, p, v, att) -> OuterOutput:
        """The paper's law toward a fixed point: k1 sig^a1(p_hold - p) + k2 sig^a2(-v) (gravity and
        drag added by the shared path); the message keeps the last payload's length, zeros."""
        if self._hold_p is None:
            self._hold_p = tuple(p.tolist())
            self.holding = True
        g = self.ctx.position
        a1, a2 = g.alpha1, g.alpha2
        a = tuple(g.k1 * sig_scalar(self._hold_p[c] - float(p[c]), a1) + g.k2 * sig_scalar(-float(v[c]), a2)
                  for c in range(3))
        thrust_n, att_d_rad, u, accel, saturated = self._from_acceleration(a, p, v, att)
        msg = self._message(k, t_s, tuple(p.tolist()), tuple(v.tolist()), accel, None, (0.0,) * self.payload_size)
        return OuterOutput(thrust_n, att_d_rad, msg, u, saturated)

    def _message(self, k, t_s, p, v, accel, estimate, payload) -> EstimateMessage:
        if estimate is None:  # no leader estimate: where this vehicle's position puts the leader
            d = self._offset
            estimate = ((p[0] - d[0], p[1] - d[1], p[2] - d[2]), v, v, tuple(accel))
        pe, pr, ve, vr = estimate
        return EstimateMessage.from_flat(self.label, k, t_s, (*pe, *pr, *ve, *vr, *p, *v, *accel), None, payload)
