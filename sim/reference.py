"""The in-process reference simulator: every vehicle and every agent core in one loop.

Step semantics (docs/design/time.md), the same the lockstep swarm uses:
  outer step k at t_k = k / outer_rate_hz:
    1. each agent reads its own vehicle's position and velocity at t_k, and its
       neighbours' messages of step k-1 (the leader's too); step 0 sees the initial
       publications (step -1, stamped t_0);
    2. it steps its core (observer, position law, (34)) and publishes its step-k message;
    3. each vehicle holds the new setpoint for inner_rate/outer_rate inner steps
       (plant + attitude law), reaching t_{k+1}.
What an agent reads of its own vehicle is what its autopilot would report: the truth, or with
sensor noise the truth plus that vehicle's errors of sample k (sim/sensors.py). The plants and
the measurement models are built by sim/plant.py, as the autopilot core builds them, from the
same seeds: a lockstep run then flies the same wind and reads the same noise.
A controller's ``Velocity`` or ``Position`` (agents/controller.py) is flown as its autopilot flies
the SET_POSITION_TARGET_LOCAL_NED it becomes (sim/autopilot.py in OFFBOARD): by the PX4-like
position controller (sim/position_control.py) on the reported state, with the parameters an
autopilot of this vehicle starts with (sim/params.py: MPC_*), its integrator started afresh
whenever the vehicle comes to position targets from attitude setpoints (``TargetFlight``).
A leader with a mission (``Scenario.mission``) is its autopilot core flying it
(sim/mission_leader.py), stepped one outer period at a time as its agent's lockstep ticks step
it, its message the state that core reports.
The setpoint is handed over as the outer loop's Euler triple. On MAVLink it travels as a
float32 quaternion, which the autopilot decodes to the same triple for any tilt below 90
degrees (the realistic profile); a lockstep run and this simulator then differ only by
that rounding. The ideal profile's setpoints (hundreds of newtons, pitch past 90 degrees)
exist only here.
"""
from __future__ import annotations

import dataclasses
import traceback
from dataclasses import dataclass, field

import numpy as np

from agents.controller import ControllerError
from agents.hosted_controller import TargetOutput
from agents.leader import VirtualLeader
from agents.messages import FLAT_SIZE, P_EST_SLICE, P_SLICE, PV_SLICE, V_EST_SLICE, V_SLICE
from agents.trust import NeighbourTrust, formation_error_m
from sim.controllers import build_controllers
from sim.mission_leader import MissionLeaderFlight, flies_mission
from sim.network import StepInbox
from sim.params import ParamTable, default_param_specs
from sim.position_control import PositionController, PositionGains, PositionSetpoint, attitude_of_thrust
from sim.plant import build_inner_loop, build_sensor
from sim.scenario import ControllerChoice, Scenario, ScenarioError


@dataclass
class RunRecord:
    """Time series at the outer steps; follower arrays are (K, N, 3) in the order of ``labels``."""

    scenario: Scenario
    t_s: np.ndarray
    labels: tuple[int, ...]  # follower labels
    leader_p_m: np.ndarray  # (K, 3) the leader's (true) position
    leader_v_mps: np.ndarray
    p_m: np.ndarray
    v_mps: np.ndarray
    att_rad: np.ndarray
    att_d_rad: np.ndarray
    thrust_n: np.ndarray  # (K, N)
    saturated: np.ndarray  # (K, N) bool
    p_est_m: np.ndarray
    v_est_mps: np.ndarray
    wall_s: float = 0.0  # how long the run took (the caller's clock: sim/ reads none)
    extra: dict = field(default_factory=dict)
    # What the agents read (the autopilots' reports); None: the truth above (no sensor noise).
    p_meas_m: np.ndarray | None = None
    v_meas_mps: np.ndarray | None = None
    att_meas_rad: np.ndarray | None = None

    @property
    def offsets_m(self) -> np.ndarray:
        off = self.scenario.offsets()
        return np.array([off[i] for i in self.labels])

    @property
    def observer_error_m(self) -> np.ndarray:
        """x_0 - xhat_i (Table 5, docs/design/departures.md), (K, N, 3)."""
        return self.leader_p_m[:, None, :] - self.p_est_m

    @property
    def observer_velocity_error_mps(self) -> np.ndarray:
        return self.leader_v_mps[:, None, :] - self.v_est_mps

    @property
    def formation_error_m(self) -> np.ndarray:
        """e_i of (7): x_0 - x_i + d_i0, (K, N, 3)."""
        return self.leader_p_m[:, None, :] - self.p_m + self.offsets_m[None, :, :]

    @property
    def attitude_error_rad(self) -> np.ndarray:
        """(39): wrap(att_d - att) in the paper's order (theta, psi, phi), (K, N, 3)."""
        return (self.att_d_rad - self.att_rad + np.pi) % (2 * np.pi) - np.pi


class TargetFlight:
    """One vehicle's autopilot flying position targets in OFFBOARD, as sim/autopilot.py does
    (``_fly_position``): the position controller with the MPC_* parameters of the vehicle's
    autopilot at start (sim/params.py's defaults for its model and MAVLink thrust full scale),
    run once per outer step on what the autopilot reports; its (34) attitude and thrust set on
    the inner loop. The controller is reset when targets follow attitude setpoints (the
    autopilot resets it when the kind of offboard setpoint changes)."""

    def __init__(self, s: Scenario, label: int, loop) -> None:
        v = s.vehicle(label)
        self.full_scale_n = s.mavlink_thrust_full_scale_n(label)
        table = ParamTable(default_param_specs(v.params, s.attitude, self.full_scale_n, s.inner_rate_hz,
                                               s.outer_rate_hz, label + 1, loop.model))
        self.gains = PositionGains.from_params(table)
        self.mass_kg = loop.model.mass_kg
        self.dt_s = 1.0 / s.outer_rate_hz
        self.controller = PositionController(loop.model.gravity_mps2)
        self.flying = False  # the last setpoint was a position target

    def fly(self, out: TargetOutput, p_m, v_mps, yaw_rad: float, loop) -> tuple[np.ndarray, float]:
        """Fly ``out.target`` from the reported position, velocity and yaw; (the triple set, thrust N)."""
        pc = self.controller
        if not self.flying:
            pc.reset(yaw_rad)
            self.flying = True
        t = out.target
        sp = PositionSetpoint(p_enu_m=t.p_enu_m, v_enu_mps=t.v_enu_mps, yaw_rad=t.yaw_rad)
        thr = pc.thrust_vector(sp, [float(c) for c in p_m], [float(c) for c in v_mps], self.gains, self.dt_s)
        att_cmd, thrust_n = attitude_of_thrust(thr, pc.yaw(sp, self.dt_s), self.full_scale_n, self.mass_kg)
        return loop.set_attitude_target(att_cmd, thrust_n), thrust_n


class ReferenceSimulator:
    def __init__(self, scenario: Scenario) -> None:
        s = scenario
        self.scenario = s
        self.dt_outer_s = 1.0 / s.outer_rate_hz
        self.dt_inner_s = 1.0 / s.inner_rate_hz
        self.n_inner = s.inner_steps_per_outer
        cores = build_controllers(s)  # sim/controllers.py: the paper's, or the scenario's choice
        self.followers = [cores[f.label] for f in s.followers]
        s.check_mission()
        # A leader with a mission: its autopilot core flies it (sim/mission_leader.py)
        self.mission = MissionLeaderFlight(s) if flies_mission(s, 0) else None
        flown = [f for f in s.vehicles if f.label != 0 or (s.leader_kind == "vehicle" and self.mission is None)]
        seed, wind = s.disturbance.seed, s.disturbance.wind
        self.inner = {f.label: build_inner_loop(f.params, f.nominal, f.plant, wind, seed, f.label, s.attitude,
                                                s.differentiator, f.initial, s.inner_rate_hz, s.outer_rate_hz)
                      for f in flown}
        self.sensors = {f.label: build_sensor(f.sensor, seed, f.label, s.outer_rate_hz) for f in flown}
        self.leader = cores[0]
        self.targets = {f.label: TargetFlight(s, f.label, self.inner[f.label]) for f in s.followers}

    def measured(self, label: int, k: int) -> tuple[np.ndarray, np.ndarray, float]:
        """What vehicle ``label``'s autopilot reports at outer step k: position, velocity, yaw
        (its true state, or that plus its sensor errors of sample k)."""
        x = self.inner[label].state_vector
        sensor = self.sensors[label]
        if sensor is None:
            return x[0:3], x[3:6], float(x[7])
        p, v, att = sensor.measure(x, k)
        return p, v, float(att[1])

    def run(self, duration_s: float | None = None, progress=None) -> RunRecord:
        s = self.scenario
        duration = s.duration_s if duration_s is None else duration_s
        n_steps = int(round(duration / self.dt_outer_s))
        K, N = n_steps + 1, len(self.followers)
        # Per outer step and follower: the vehicle's 12-state, the setpoint's triple, thrust,
        # saturation and the published message (EstimateMessage.flat); the leader's message.
        rec_x = np.zeros((K, N, 12))
        rec_att_d = np.zeros((K, N, 3))
        rec_msg = np.zeros((K, N, FLAT_SIZE))
        rec_leader = np.zeros((K, FLAT_SIZE))
        noisy = any(m is not None for m in self.sensors.values())
        rec_meas = np.zeros((K, N, 9)) if noisy else None
        rec_leader_x = np.zeros((K, 6))  # a flown leader's true position and velocity
        thrust = np.zeros((K, N))
        saturated = np.zeros((K, N), dtype=bool)
        t_axis = np.arange(K) * self.dt_outer_s

        # Step -1: every agent's initial publication, stamped t_0.
        inbox = {}
        virtual = isinstance(self.leader, VirtualLeader)
        if virtual:
            inbox[0] = self.leader.message(-1, 0.0)
        elif self.mission is not None:
            inbox[0] = self.mission.message(-1, 0.0)
        else:
            p, v, _ = self.measured(0, 0)
            inbox[0] = self.leader.step(-1, 0.0, p, v).message
        for core in self.followers:
            p, v, _ = self.measured(core.label, 0)
            inbox[core.label] = core.initial_message(0.0, p, v)

        pairs = [(n, core, self.inner[core.label]) for n, core in enumerate(self.followers)]
        loops = list(self.inner.values())
        emulated = not s.network.clean
        if s.faults:
            raise ScenarioError("the reference simulator runs no process faults (kill, stop, restart): those need "
                                "the swarm's processes (`formation run`); the network model it does run")
        if emulated:  # the network emulated on whole steps, as the lockstep buses do (sim/network.py)
            step_inboxes = {core.label: StepInbox(s.network, core.label, core.neighbour_labels, self.dt_outer_s)
                            for core in self.followers}
            trusts = {core.label: NeighbourTrust(core.neighbour_labels, s.neighbour_timeout_s, s.offsets(),
                                                 s.readmit_margin_m) for core in self.followers}
            offsets = s.offsets()
            lag = max(d.max_lag_steps for si in step_inboxes.values() for d in si.deliveries.values())
            history = {label: {-1: msg} for label, msg in inbox.items()}  # step -> message, the last few steps
        for k in range(K):
            t = k * self.dt_outer_s
            outbox = {}
            if virtual:
                outbox[0] = msg0 = self.leader.message(k, t)
            elif self.mission is not None:
                rec_leader_x[k] = self.mission.state_vector[0:6]
                outbox[0] = msg0 = self.mission.message(k, t)
            else:
                rec_leader_x[k] = self.inner[0].state_vector[0:6]
                out0 = self.leader.step(k, t, *self.measured(0, k))
                self.inner[0].set_attitude_target(out0.att_d_rad, out0.thrust_n, keep_branch=True)
                outbox[0] = msg0 = out0.message
            rec_leader[k] = msg0.flat
            for n, core, loop in pairs:
                x = loop.state_vector
                if emulated:
                    newest = step_inboxes[core.label].advance(k, lambda j, step: history[j].get(step))
                    own = history[core.label].get(k - 1, history[core.label].get(-1))
                    inbox = trusts[core.label].inbox(t, newest, (), formation_error_m(own, offsets[core.label], t))
                sensor = self.sensors[core.label]
                if sensor is None:
                    meas = x
                else:
                    rec_meas[k, n] = x[0:9] + sensor.error(k)
                    meas = rec_meas[k, n]
                try:
                    out = core.outer_step(k, t, meas[0:3], meas[3:6], meas[6:9], inbox)
                except ControllerError:
                    raise
                except Exception as exc:  # a controller that makes its own messages (no host to catch it)
                    raise step_error(core, k, t, exc) from exc
                flight = self.targets[core.label]
                if isinstance(out, TargetOutput):  # flown by the autopilot's position controller
                    rec_att_d[k, n], thrust[k, n] = flight.fly(out, meas[0:3], meas[3:6], float(meas[7]), loop)
                else:
                    flight.flying = False
                    rec_att_d[k, n] = loop.set_attitude_target(out.att_d_rad, out.thrust_n, keep_branch=True)
                    thrust[k, n] = out.thrust_n
                outbox[core.label] = out.message
                rec_x[k, n] = x
                rec_msg[k, n] = out.message.flat
                saturated[k, n] = out.saturated
            inbox = outbox
            if emulated:
                for label, msg in outbox.items():
                    history[label][k] = msg
                    history[label].pop(k - lag - 2, None)
            if k < K - 1:
                for loop in loops:
                    loop.advance(self.n_inner)
                if self.mission is not None:
                    self.mission.advance()
            if progress is not None:
                progress(k + 1, K)
        # The leader's message: p_m and v_mps, what it read of itself; a follower's: p_est, v_est.
        if not virtual:  # the formation error is about the leader's true state
            rec_leader[:, PV_SLICE] = rec_leader_x
        if noisy:  # a follower without noise reads its truth
            for n, core in enumerate(self.followers):
                if self.sensors[core.label] is None:
                    rec_meas[:, n] = rec_x[:, n, 0:9]
        meas = (None, None, None) if rec_meas is None else (rec_meas[:, :, 0:3].copy(), rec_meas[:, :, 3:6].copy(),
                                                            rec_meas[:, :, 6:9].copy())
        record = RunRecord(s, t_axis, tuple(c.label for c in self.followers), rec_leader[:, P_SLICE].copy(),
                           rec_leader[:, V_SLICE].copy(), rec_x[:, :, 0:3].copy(), rec_x[:, :, 3:6].copy(),
                           rec_x[:, :, 6:9].copy(), rec_att_d, thrust, saturated, rec_msg[:, :, P_EST_SLICE].copy(),
                           rec_msg[:, :, V_EST_SLICE].copy(), p_meas_m=meas[0], v_meas_mps=meas[1], att_meas_rad=meas[2])
        if emulated:
            record.extra["messages_lost"] = {str(l): sum(si.lost.values()) for l, si in step_inboxes.items()}
            record.extra["neighbour_changes"] = {str(l): tr.change_count for l, tr in trusts.items()}
            record.extra["trust_changes"] = [(c.t_s, l, c.neighbour, c.trusted, c.reason)
                                             for l, tr in trusts.items() for c in tr.changes]
        return record


def step_error(core, k: int, t_s: float, exc: Exception) -> ControllerError:
    """The ControllerError of an exception a controller's own outer_step raised (not hosted:
    HostedController raises ControllerError itself)."""
    name = f"{type(core).__module__}:{type(core).__qualname__}"
    return ControllerError(getattr(core, "label", -1), k, t_s, name, f"outer_step raised {type(exc).__name__}: {exc}",
                           traceback.format_exc())


WARM_UP_STEPS = 2  # outer steps ``load_kernels`` runs: every kernel of a step is called by the second


def load_kernels(scenario: Scenario) -> None:
    """Compile, or load from numba's cache, every compiled kernel the scenario's cores run
    (WARM_UP_STEPS outer steps of the reference simulator). A process calls it before its clock
    starts: the first call of a kernel in a process loads or compiles it, a pause a real-time loop
    must not take mid-run (its size: docs/results/numerics.md)."""
    ReferenceSimulator(dataclasses.replace(scenario, faults=())).run(WARM_UP_STEPS / scenario.outer_rate_hz)


def load_swarm_kernels(scenario: Scenario) -> None:
    """``load_kernels`` for every process of a swarm: the agents' cores, and, when a user's
    controller is chosen, the paper's cores too (the autopilots load the kernels with them,
    bridge/cli/autopilot.py)."""
    load_kernels(scenario)
    if not scenario.controllers.paper:
        load_kernels(dataclasses.replace(scenario, controllers=ControllerChoice()))
