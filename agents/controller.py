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
- ``Velocity(v_mps, yaw_rad=None)``: the velocity it wants (ENU, m/s), flown by the autopilot's
  position controller (PX4's mc_pos_control: velocity PID -> acceleration -> thrust and
  attitude, with its MPC_* parameters; sim/position_control.py). The agent sends it as
  SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, position and acceleration ignored);
  the reference simulator flies it with the same controller and the autopilot's default
  parameters.
- ``Position(p_m, v_mps=None, yaw_rad=None)``: the position it wants (ENU, m), with an optional
  velocity feed-forward (ENU, m/s), flown and sent the same way (PX4's position P loop first).
  For both, ``yaw_rad`` is the paper's psi (ENU yaw, rad); None: psi_d, the context's
  ``yaw_d_rad``. The thrust and attitude are the autopilot's: the agent's log has NaN for them
  (the reference simulator's record has its position controller's), and the message's
  commanded acceleration is zero.
- an ``OuterOutput`` (agents/follower.py): a setpoint with the message already made (what the
  paper's follower returns).

All four first forms take ``payload=(...)`` (what it publishes, below) and ``leader_estimate=(p_est,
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
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol

import numpy as np

from agents.follower import OuterOutput
from agents.messages import EstimateMessage
from agents.nominal import NominalVehicle
from agents.position import PositionGains
from agents.thrust_attitude import ActuatorProfile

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


@dataclass(frozen=True)
class Velocity:
    """A velocity setpoint for the autopilot's position controller (ENU, m/s); see the module
    docstring. Sent as SET_POSITION_TARGET_LOCAL_NED (PX4's offboard velocity control).

    Attributes
    ----------
    v_mps : array_like
        3 finite numbers: the velocity wanted of the vehicle, paper's frame (x East, y North, z Up).
    yaw_rad : float or None
        psi, the yaw to fly (rad, the paper's: from East, counter-clockwise); None: the
        context's ``yaw_d_rad``.
    payload : tuple of float
        As for ``Acceleration``.
    leader_estimate : tuple or None
        As for ``Acceleration``.
    """

    v_mps: Any
    yaw_rad: float | None = None
    payload: tuple = ()
    leader_estimate: Any = None


@dataclass(frozen=True)
class Position:
    """A position setpoint for the autopilot's position controller (ENU, m), with an optional
    velocity feed-forward; see the module docstring. Sent as SET_POSITION_TARGET_LOCAL_NED
    (PX4's offboard position control).

    Attributes
    ----------
    p_m : array_like
        3 finite numbers: the position wanted, paper's frame (the swarm's, x East, y North, z Up).
    v_mps : array_like or None
        3 finite numbers: a velocity feed-forward (ENU, m/s) added to the position loop's
        output, as PX4 adds a trajectory setpoint's velocity; None: none.
    yaw_rad : float or None
        As for ``Velocity``.
    payload : tuple of float
        As for ``Acceleration``.
    leader_estimate : tuple or None
        As for ``Acceleration``.
    """

    p_m: Any
    v_mps: Any = None
    yaw_rad: float | None = None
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
