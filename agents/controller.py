"""The controller interface: what a distributed formation controller is to this product.

A controller is the outer loop of one follower: the code an agent process
(bridge/nodes/agent.py) and the reference simulator (sim/reference.py) step once per outer
period, between the vehicle's autopilot and the neighbours on the bus. The paper's follower
(agents/follower.py ``FollowerCore``) and its flown leader (agents/leader.py
``LeaderVehicleCore``) implement it; so does a user's class, given with ``formation run|simulate
--controller MODULE:CLASS`` or a scenario's ``[controller]`` entry (examples/linear_consensus.py).

Construction, once per agent process (and once per follower in the reference simulator):
``Class(context)`` with a ``ControllerContext``: the vehicle's label, its neighbours and their
weights a_ij of (6) (the leader, label 0, among them if it is one), every label's offset d_i0
(m, ENU), the outer step dt_s, the laws' model of the vehicle (mass, g, drag), the actuator
profile, the yaw it is to hold, the ``params`` of its ``[controller]`` entry, the scenario's
initial leader estimate for it (Table 4), and the whole scenario model. An exception here
refuses the run before anything starts.

Each outer step k (at t_s = k dt_s): ``outer_step(k, t_s, p_m, v_mps, att_rad, inbox)``, where

- ``p_m``, ``v_mps``: the vehicle's position [m] and velocity [m/s], (3,) float arrays in the
  paper's inertial frame (x East, y North, z Up); ``att_rad``: its attitude (theta, psi, phi)
  [rad] in the paper's order (1). What its autopilot reports (with sensor noise, not the truth).
  Read only: copy before keeping.
- ``inbox``: {label: EstimateMessage} (agents/messages.py), the latest message of each neighbour
  it trusts now, all of step k - 1 in lockstep (docs/design/time.md). A neighbour whose newest
  message is too old, or whose process is gone, is missing (its a_ij is 0 this step: the
  switching topology, agents/trust.py); ``msg.predicted_xyz(t_s)`` brings one to t_s. When no
  neighbour is trusted the shell holds the vehicle where it is and does not call ``outer_step``
  (docs/design/faults-network.md).

It returns one of:

- ``Acceleration(a_mps2)``: the acceleration it wants of the vehicle (ENU, m/s^2, gravity not
  included). The shell adds what the model cancels, u = a + (k/m) v + g e_z as (19)-(21) do,
  applies the profile's limits and turns u into thrust and attitude with the shared (34)
  (agents/thrust_attitude.py), as for the paper's follower.
- ``AttitudeThrust(att_d_rad, thrust_n)``: the setpoint itself, (theta_d, psi_d, phi_d) [rad] and
  the thrust [N], sent as is (over MAVLink, the thrust must stay within the profile's maximum).
- an ``OuterOutput`` (agents/follower.py): a setpoint with the message already made (what the
  paper's follower returns).

Both first forms take ``payload=(...)`` (what it publishes, below) and ``leader_estimate=(p_est,
p_est_rate, v_est, v_est_rate)``, four 3-vectors of its estimate of the leader, if it keeps one.

What it publishes: after each step the shell publishes one message for it on the bus, in the bus's versioned
envelope (bridge/bus/wire.py): label, step k, t_s, its leader estimate (without one: the
leader where its own position puts it, p - d_i0, moving with v), the vehicle's position and
velocity as read, the acceleration commanded (after the limits, from (17)), and its
``payload``: a tuple of floats it defines (at most ``PAYLOAD_MAX``, finite, within
+-``PAYLOAD_VALUE_MAX``), which the neighbours read as ``msg.payload``. The class declares its
length as ``payload_size`` (default 0); every step's payload must have that length. Before step
0 it publishes ``initial_payload(t_s, p_m, v_mps)`` if it defines one, else zeros.

Optional attributes: ``neighbour_labels`` (whose messages it reads: a subset of its graph
neighbours; default all of them), ``payload_size``, ``initial_payload``.

Errors: a class without ``outer_step``, or whose constructor or method signatures do not fit, is
refused before the run starts (``check_controller_class``). A step that raises, or returns
something else than the above (a vector not of 3 finite numbers, a payload of another length),
raises ``ControllerError`` naming the vehicle, the step and the traceback; the agent process
exits with it and the launcher stops the run.
"""
from __future__ import annotations

import inspect
import math
import traceback
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol

import numpy as np

from agents.finite_time import sig_scalar
from agents.follower import OuterOutput
from agents.follower_kernel import commanded_acceleration_xyz
from agents.frames import rotation_from_euler
from agents.messages import EstimateMessage
from agents.nominal import NominalVehicle
from agents.position import PositionGains
from agents.thrust_attitude import ActuatorProfile, desired_thrust_attitude_xyz, limit_command_xyz, limit_constants

PAYLOAD_MAX = 600  # floats: the envelope's limit (bridge/bus/wire.py PLAN_MAX)
PAYLOAD_VALUE_MAX = 1e7  # |value|: the envelope's limit (bridge/bus/wire.py VALUE_MAX)


@dataclass(frozen=True)
class ControllerContext:
    """What a controller is built with (the module docstring). Units SI, frames the paper's.

    Attributes
    ----------
    label : int
        This vehicle's label (1..N for a follower; 0 is the leader).
    neighbours : Mapping[int, float]
        Label -> a_ij of (6), the weight of each neighbour (the leader, 0, among them if it is one).
    offsets_m : Mapping[int, numpy.ndarray]
        Label -> d_i0, every label's offset from the leader (ENU, m); the leader's is zero.
    dt_s : float
        The outer step, s.
    model : NominalVehicle
        The laws' model of this vehicle: mass, g, drag (not the plant's truth).
    profile : ActuatorProfile
        The actuator limits the shell applies to an ``Acceleration``.
    yaw_d_rad : float
        psi_d, the yaw to hold, rad.
    position : PositionGains
        The scenario's ``[position_control]``: the paper's law, and the shell's hold.
    params : Mapping[str, Any]
        The ``params`` of the vehicle's ``[controller]`` entry (and ``--controller-param``).
    leader_estimate0 : tuple of numpy.ndarray
        The scenario's initial leader estimate (p, v) for this vehicle (Table 4).
    scenario : Any
        The whole scenario model (sim/scenario.py), for what the fields above leave out.
    """

    label: int
    neighbours: Mapping[int, float]  # label -> a_ij of (6); 0 is the leader
    offsets_m: Mapping[int, np.ndarray]  # label -> d_i0 (ENU, m); the leader's is zero
    dt_s: float  # the outer step
    model: NominalVehicle  # the laws' model of this vehicle: mass, g, drag (not the plant's truth)
    profile: ActuatorProfile  # the actuator limits the shell applies to an Acceleration
    yaw_d_rad: float  # psi_d, the yaw to hold
    position: PositionGains  # the scenario's [position_control]: the paper's law, and the shell's hold
    params: Mapping[str, Any] = field(default_factory=dict)  # the [controller] entry's params
    leader_estimate0: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros(3))  # Table 4: (p, v) at t = 0
    scenario: Any = None  # the whole scenario model (sim/scenario.py), for what the fields above leave out

    @property
    def offset_m(self) -> np.ndarray:
        """This vehicle's d_i0."""
        return self.offsets_m[self.label]


@dataclass(frozen=True)
class Acceleration:
    """The acceleration a controller wants (ENU, m/s^2, without gravity); see the module docstring.

    Attributes
    ----------
    a_mps2 : array_like
        3 finite numbers: the acceleration wanted of the vehicle, gravity not included.
    payload : tuple of float
        What the neighbours read as ``msg.payload`` (``payload_size`` long).
    leader_estimate : tuple or None
        ``(p_est_m, p_est_rate_mps, v_est_mps, v_est_rate_mps2)``, four 3-vectors, if the
        controller keeps an estimate of the leader.
    """

    a_mps2: Any
    payload: tuple = ()
    leader_estimate: Any = None  # (p_est_m, p_est_rate_mps, v_est_mps, v_est_rate_mps2) or None


@dataclass(frozen=True)
class AttitudeThrust:
    """An attitude and thrust setpoint, sent to the autopilot as is.

    Attributes
    ----------
    att_d_rad : array_like
        (theta_d, psi_d, phi_d), rad.
    thrust_n : float
        The thrust, N (over MAVLink it must stay within the profile's maximum).
    payload : tuple of float
        As for ``Acceleration``.
    leader_estimate : tuple or None
        As for ``Acceleration``.
    """

    att_d_rad: Any
    thrust_n: float
    payload: tuple = ()
    leader_estimate: Any = None


class Controller(Protocol):
    """What the agent process and the reference simulator step (the module docstring).

    A user's class needs only ``outer_step``; ``HostedController`` wraps it into this.
    """

    label: int
    neighbour_labels: tuple[int, ...]

    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        """The message published before step 0."""
        ...

    def outer_step(self, k: int, t_s: float, p_m, v_mps, att_rad, inbox: dict) -> OuterOutput:
        """One outer step: the setpoint for the autopilot and the message for the neighbours."""
        ...


class ControllerError(RuntimeError):
    """A controller failed: the message names the vehicle, the step and what went wrong.

    Attributes
    ----------
    label : int
        The vehicle.
    step : int or None
        The outer step (None: before the first, e.g. in the constructor).
    t_s : float or None
        The step's sim time, s.
    controller : str
        The class, as MODULE:CLASS.
    what : str
        What went wrong, in one line.
    details : str
        The traceback of the controller's own code.
    """

    def __init__(self, label: int, step: int | None, t_s: float | None, controller: str, what: str,
                 details: str = "") -> None:
        where = f"vehicle {label}" + (f", step {step} (t = {t_s:.3f} s)" if step is not None else "")
        super().__init__(f"controller {controller}: {where}: {what}" + (f"\n{details.rstrip()}" if details else ""))
        self.label, self.step, self.t_s, self.controller, self.what, self.details = label, step, t_s, controller, what, details


def check_controller_class(cls, name: str = "") -> list[str]:
    """What keeps ``cls`` from being a controller.

    Parameters
    ----------
    cls : type
        The class to check.
    name : str, optional
        How the problems name it (default: its qualified name).

    Returns
    -------
    list of str
        One line per problem, empty if there is none: not a class, no callable
        ``outer_step(k, t_s, p_m, v_mps, att_rad, inbox)``, a constructor that does not take one
        context, a ``payload_size`` that is not an integer in 0..PAYLOAD_MAX.
    """
    name = name or getattr(cls, "__qualname__", repr(cls))
    if not inspect.isclass(cls):
        return [f"{name} is not a class (got {type(cls).__name__})"]
    problems = []
    step = getattr(cls, "outer_step", None)
    if step is None or not callable(step):
        problems.append(f"{name} has no method outer_step(k, t_s, p_m, v_mps, att_rad, inbox)")
    elif not _takes(step, 7):
        problems.append(f"{name}.outer_step{_signature(step)} does not take (self, k, t_s, p_m, v_mps, att_rad, inbox)")
    if not _takes(cls.__init__, 2) and cls.__init__ is not object.__init__:
        problems.append(f"{name}.__init__{_signature(cls.__init__)} does not take (self, context)")
    elif cls.__init__ is object.__init__:
        problems.append(f"{name} has no constructor taking a ControllerContext")
    init_payload = getattr(cls, "initial_payload", None)
    if init_payload is not None and (not callable(init_payload) or not _takes(init_payload, 4)):
        problems.append(f"{name}.initial_payload must be a method (self, t_s, p_m, v_mps)")
    size = getattr(cls, "payload_size", 0)
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= PAYLOAD_MAX:
        problems.append(f"{name}.payload_size must be an integer in 0..{PAYLOAD_MAX}, got {size!r}")
    return problems


def _signature(fn) -> str:
    try:
        return str(inspect.signature(fn))
    except (TypeError, ValueError):
        return "(...)"


def _takes(fn, n: int) -> bool:
    """Whether fn (a function as found on the class: self counts) accepts n positional arguments."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return True  # a builtin: cannot tell, let the first call say
    try:
        sig.bind(*range(n))
        return True
    except TypeError:
        return False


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
        if not isinstance(result, (Acceleration, AttitudeThrust)):
            raise ControllerError(self.label, k, t_s, self.name, "outer_step must return Acceleration, "
                                  f"AttitudeThrust or OuterOutput, got {type(result).__name__}: {result!r}")
        try:
            estimate = None
            if result.leader_estimate is not None:
                if len(result.leader_estimate) != 4:
                    raise ValueError("leader_estimate must be 4 vectors (p_est, p_est_rate, v_est, v_est_rate)")
                estimate = tuple(_vector3(x, f"leader_estimate[{i}]") for i, x in enumerate(result.leader_estimate))
            if isinstance(result, Acceleration):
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
        thrust_n, att_d_rad, u, accel, saturated = out
        payload = self._payload(k, t_s, result.payload)
        msg = self._message(k, t_s, tuple(p.tolist()), tuple(v.tolist()), accel, estimate, payload)
        return OuterOutput(thrust_n, att_d_rad, msg, u, saturated)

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
