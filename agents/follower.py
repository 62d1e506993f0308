"""One follower's outer loop: observer (10)-(12), position law (19)-(21), limits, (34).

The core of the follower agent process and of the reference simulator (the same object).
Inputs each step: the step index and sim time, the vehicle's own position and velocity,
and the latest message of each neighbour (from the previous step). Output: the attitude
and thrust setpoint, and the message to publish. Nothing global, no I/O.

The step's arithmetic is one compiled function, ``outer_step_kernel`` (agents/follower_kernel.py);
``FollowerCore`` holds its state and constants as float arrays and turns messages into rows
and back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.follower_kernel import (
    CHANNELS, C_A1, C_A2, C_A_MAX, C_ALPHA, C_AZ_MIN, C_DRAG, C_DT, C_ETA, C_G, C_K1, C_K2, C_LEADER, C_LIMITED, C_MASS,
    C_PIPELINED, C_PREDICT, C_SIZE, C_TAN_TILT, C_YAW_D, NB_A, NB_LAW, O_ATT_D, O_MSG, O_SATURATED, O_THRUST, O_U,
    OUT_SIZE, PIPE_SIZE, S_HOLDING, S_P_EST, S_P_RATE, S_STARTED, S_T, S_V_EST, S_V_RATE, STATE_SIZE,
    commanded_acceleration_xyz, outer_step_kernel,
)
from agents.messages import FLAT_SIZE, ROW_SIZE, EstimateMessage
from agents.nominal import NominalVehicle
from agents.observer import ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import ActuatorProfile, limit_constants


def commanded_acceleration(u_mps2: np.ndarray, v_mps: np.ndarray, drag_per_s: np.ndarray,
                           gravity_mps2: float) -> np.ndarray:
    """The acceleration (17) gives for the (limited) command u: u - (k/m) v - g e_z."""
    (ux, uy, uz), (vx, vy, vz), (kx, ky, kz) = (np.asarray(a, dtype=float).tolist() for a in (u_mps2, v_mps, drag_per_s))
    return np.array(commanded_acceleration_xyz(ux, uy, uz, vx, vy, vz, kx, ky, kz, float(gravity_mps2)))


def floats3(a) -> tuple[float, float, float]:
    """A 3-vector (array or sequence) as a tuple of Python floats."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        x, y, z = a.tolist()
        return x, y, z
    x, y, z = a
    return float(x), float(y), float(z)


@dataclass(frozen=True)
class OuterOutput:
    thrust_n: float
    att_d_rad: np.ndarray  # (theta_d, psi_d, phi_d)
    message: EstimateMessage
    u_mps2: np.ndarray  # the law's command before limits
    saturated: bool



class FollowerCore:
    """One follower's outer loop around ``outer_step_kernel``: the paper's follower, an
    implementation of the controller interface (agents/controller.py; built from a
    ControllerContext by sim/controllers.py ``PaperFollower``)."""

    def __init__(self, label: int, neighbours: dict[int, float], offsets_m: dict[int, np.ndarray],
                 model: NominalVehicle, observer: ObserverGains, position: PositionGains,
                 profile: ActuatorProfile, yaw_d_rad: float, p_est0_m, v_est0_mps,
                 predict_neighbours: bool = True, dt_s: float | None = None,
                 exchange: ObserverExchange | None = None) -> None:
        if not neighbours:
            raise ValueError(f"follower {label} has no neighbours")
        exchange = exchange or ObserverExchange()
        self.exchange = exchange
        pipelined = exchange.kind == "pipelined"
        if pipelined and not dt_s:
            raise ValueError("the pipelined exchange needs the outer step dt_s")
        self.label = label
        self.neighbour_labels = tuple(sorted(neighbours))
        self.weights = np.array([neighbours[j] for j in self.neighbour_labels], dtype=float)
        self.offset_m = np.asarray(offsets_m[label], dtype=float)
        self.nb_offset_m = np.array([offsets_m[j] for j in self.neighbour_labels], dtype=float)
        self.model = model
        self.observer = observer
        self.position = position
        self.profile = profile
        self.yaw_d_rad = float(yaw_d_rad)
        self.predict_neighbours = predict_neighbours
        self.dt_s = dt_s  # the outer step: the observer's sig term is integrated exactly over it
        self.drag_per_s = np.array(model.drag_per_s)
        g = model.gravity_mps2
        a_max, a_z_min, tan_tilt, limited = limit_constants(profile, g)
        c = np.zeros(C_SIZE)
        c[C_DT], c[C_G], c[C_MASS], c[C_YAW_D] = float(dt_s or 0.0), g, model.mass_kg, self.yaw_d_rad
        c[C_ETA:C_ETA + 3], c[C_ALPHA:C_ALPHA + 3] = observer.eta, observer.alpha
        c[C_K1], c[C_K2], c[C_A1], c[C_A2] = position.k1, position.k2, position.alpha1, position.alpha2
        c[C_DRAG:C_DRAG + 3] = self.drag_per_s
        c[C_A_MAX], c[C_AZ_MIN], c[C_TAN_TILT], c[C_LIMITED] = a_max, a_z_min, tan_tilt, float(limited)
        c[C_PREDICT], c[C_PIPELINED] = float(predict_neighbours), float(pipelined)
        c[C_LEADER] = float(self.neighbour_labels.index(0)) if 0 in neighbours else -1.0
        self._c = np.concatenate([c, exchange.weights()]) if pipelined else c
        # Per neighbour: a_ij, d_ij = d_i0 - d_j0, w_ij (the gain rule's weights in (19)-(21))
        self._leader_index = int(c[C_LEADER])
        self._nbc = np.column_stack([self.weights, self.offset_m - self.nb_offset_m,
                                     position.law_weights(self.weights, self._leader_index)])
        self._state = np.zeros(STATE_SIZE)
        self._state[S_P_EST:S_P_EST + 3] = np.asarray(p_est0_m, dtype=float)
        self._state[S_V_EST:S_V_EST + 3] = np.asarray(v_est0_mps, dtype=float)
        n, m = len(self.neighbour_labels), exchange.steps if pipelined else 1
        self._rows = np.zeros((n, ROW_SIZE))  # the inbox, as outer_step_kernel reads it
        # The pipelined exchange's inbox (the neighbours' plans) and memory (outer_step_kernel)
        self._plans = np.zeros((n, CHANNELS, m, 3))
        self._memory = np.zeros((CHANNELS, 3, m + 1, 3))
        self._pipe = np.zeros(PIPE_SIZE)
        self._plan_size = exchange.plan_size
        self._trusted = (True,) * n  # which neighbours the last step had in its sums

    @property
    def holding(self) -> bool:
        """The last step trusted no neighbour: it held the vehicle where it was."""
        return self._state[S_HOLDING] != 0.0

    @property
    def p_est_m(self) -> np.ndarray:
        """The observer's estimate of the leader's position (as of the last step)."""
        return self._state[S_P_EST:S_P_EST + 3].copy()

    @property
    def v_est_mps(self) -> np.ndarray:
        return self._state[S_V_EST:S_V_EST + 3].copy()

    def set_estimate(self, p_est_m, v_est_mps, t_s: float) -> None:
        """Start the observer from this estimate at t_s (an agent joining mid-run), its rates zero."""
        self._state[S_P_EST:S_P_EST + 3] = np.asarray(p_est_m, dtype=float)
        self._state[S_V_EST:S_V_EST + 3] = np.asarray(v_est_mps, dtype=float)
        self._state[S_P_RATE:S_V_RATE + 3] = 0.0
        self._state[S_T] = t_s
        self._state[S_STARTED] = 1.0

    def initial_message(self, t_s: float, p_m, v_mps) -> EstimateMessage:
        """What the follower publishes before its first step (step -1): estimate, zero rates."""
        self._state[S_T] = t_s
        self._state[S_STARTED] = 1.0
        zero = (0.0, 0.0, 0.0)
        st = self._state.tolist()
        return EstimateMessage(self.label, -1, t_s, st[S_P_EST:S_P_EST + 3], zero, st[S_V_EST:S_V_EST + 3], zero,
                               floats3(p_m), floats3(v_mps), zero, (0.0,) * self._plan_size)

    def step(self, k: int, t_s: float, p_m, v_mps, inbox: dict[int, EstimateMessage],
             yaw_rad: float | None = None) -> OuterOutput:
        """``outer_step`` with the yaw alone (None: psi_d, (34) as printed)."""
        return self.outer_step(k, t_s, p_m, v_mps, (0.0, self.yaw_d_rad if yaw_rad is None else yaw_rad, 0.0), inbox)

    def outer_step(self, k: int, t_s: float, p_m, v_mps, att_rad, inbox: dict[int, EstimateMessage]) -> OuterOutput:
        """One outer step at t_s (the controller interface, agents/controller.py); of the attitude
        (theta, psi, phi) only the yaw is used, as the frame of (34) (see thrust_attitude).

        inbox: the latest message of each neighbour this follower trusts now. A neighbour missing
        from it is out of the sums (its a_ij of (6) is 0 for this step: the switching topology of
        the paper's future work); with none left the vehicle holds where it is (``holding``)."""
        rows = self._rows
        trusted = tuple(map(inbox.__contains__, self.neighbour_labels))
        if trusted != self._trusted:
            self._trusted = trusted
            self._nbc[:, NB_A] = self.weights * np.array(trusted, dtype=float)
            self._nbc[:, NB_LAW] = self.position.law_weights(self._nbc[:, NB_A], self._leader_index)
        for i, j in enumerate(self.neighbour_labels):
            msg = inbox.get(j)
            if msg is None:
                continue
            rows[i] = msg.row_values()
            if self._plan_size and j != 0:
                if len(msg.plan) != self._plan_size:
                    raise ValueError(f"follower {self.label}: neighbour {j}'s message carries a plan of "
                                     f"{len(msg.plan)} values, the pipelined exchange needs {self._plan_size}")
                plan = np.reshape(msg.plan, (CHANNELS, -1, 3))
                # A plan starts at the step after the message's; one older than the last step
                # (real time: a late or lost message) is shifted to line up, its last entry held.
                late = min(max(int(round((t_s - msg.t_s) / self.dt_s)) - 1, 0), plan.shape[1] - 1)
                if late:
                    plan = np.concatenate([plan[:, late:], np.repeat(plan[:, -1:], late, axis=1)], axis=1)
                self._plans[i] = plan
        # Fresh writable arrays whatever the caller passed (a view, a tuple): the kernel is
        # compiled for one type of each argument, and load_kernels loads just that one.
        p, v = np.array(p_m, dtype=float), np.array(v_mps, dtype=float)
        if p.shape != (3,) or v.shape != (3,):
            raise ValueError(f"follower {self.label}: position and velocity must have 3 components")
        out = outer_step_kernel(self._c, self._nbc, self._state, rows, float(t_s), p, v, float(att_rad[1]),
                                self._plans, self._memory, self._pipe)
        o = out.tolist()
        # No row handed over: a receiver fills its inbox from the floats (row_values); making
        # the read-only row here cost more than that, on every step of every follower.
        msg = EstimateMessage.from_flat(self.label, k, t_s, tuple(o[O_MSG:O_MSG + FLAT_SIZE]), None, tuple(o[OUT_SIZE:]))
        return OuterOutput(o[O_THRUST], out[O_ATT_D:O_ATT_D + 3], msg, out[O_U:O_U + 3], o[O_SATURATED] != 0.0)
