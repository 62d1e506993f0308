"""A scenario packed into the arrays of the compiled loop (sim/engine_kernel.py ``run_steps``), and
its results unpacked into the general loop's RunRecord.

The packing starts from the general loop's own objects (``ReferenceSimulator``: the cores, the
inner loops, the sensor models, built as sim/controllers.py and sim/plant.py build them), takes
their constants and states as they are (the arrays their kernels read: FollowerCore's ``_c``,
``_nbc``, ``_state``, ``_memory``; InnerLoop's ``_constants`` and ``_s``; the blocks a WindField
and a SensorModel make, ``_samples`` and ``_errors``: this module is their one reader outside
their classes), and steps -1 (the initial publications) with them: the compiled loop then starts
from exactly the general loop's state. The random streams (turbulence,
sensor noise) and the network's per-edge deliveries are functions of (seed, vehicle or edge,
step), made here for the whole run.
"""
from __future__ import annotations

import numpy as np

from agents.follower_kernel import C_LEADER, CHANNELS, PIPE_SIZE, STATE_SIZE
from agents.leader import VirtualLeader
from agents.messages import ROW_SIZE
from agents.thrust_attitude import limit_constants
from sim.engine_kernel import (
    G_DEGREE_CAP, G_DT, G_EMULATED, G_HAS_MARGIN, G_MARGIN, G_MAX_LAG, G_N_INNER, G_PIPELINED, G_SIZE, G_TIMEOUT,
    G_VIRTUAL, L_A1, L_A2, L_A_MAX, L_AZ_MIN, L_CENTER, L_CLIMB, L_DRAG, L_G, L_K1, L_K2, L_LIMITED, L_MASS, L_PHASE,
    L_RADIUS, L_RATE, L_SIZE, L_TAN_TILT, L_YAW_D, NO_STEP, T_FOLLOWER, T_NEIGHBOUR, T_REASON, T_SIZE, T_STEP,
    T_TRUSTED, T_VALUE,
)
from sim.engine_network import edge_arrivals, lost_counts, max_lag_steps, reason_text
from sim.inner_kernel import STATE_SIZE as INNER_STATE_SIZE
from sim.random_streams import BLOCK
from sim.reference import ReferenceSimulator, RunRecord

RING_SPARE_STEPS = 2  # ring slots beyond the network's longest lag (the last step and this one)


def _blocks(n: int) -> range:
    return range(-(-n // BLOCK))


def wind_samples(field, n: int) -> np.ndarray:
    """Samples 0 .. n - 1 of a vehicle's WindField, made block by block by the field itself."""
    out = np.empty((n, 3))
    for b in _blocks(n):
        field.velocity_enu(b * BLOCK)  # the field makes block b (its filter run, to ENU, the mean)
        rows = field._samples if field.turbulent else np.tile(field.velocity_enu(0), (BLOCK, 1))
        m = min(BLOCK, n - b * BLOCK)
        out[b * BLOCK:b * BLOCK + m] = rows[:m]
    return out


def sensor_errors(model, n: int) -> np.ndarray:
    """Samples 0 .. n - 1 of a vehicle's SensorModel errors, made block by block by the model."""
    out = np.empty((n, 9))
    for b in _blocks(n):
        model.error(b * BLOCK)  # the model makes block b (its bias walk and white noise)
        m = min(BLOCK, n - b * BLOCK)
        out[b * BLOCK:b * BLOCK + m] = model._errors[:m]
    return out


def leader_constants(sim: ReferenceSimulator) -> np.ndarray:
    """The leader's trajectory and (flown) law as ``lc`` (sim/engine_kernel.py L_ names)."""
    s = sim.scenario
    lc = np.zeros(L_SIZE)
    h = s.trajectory
    lc[L_RADIUS], lc[L_RATE], lc[L_CLIMB], lc[L_PHASE] = h.radius_m, h.rate_radps, h.climb_mps, h.phase_rad
    lc[L_CENTER:L_CENTER + 3] = h.center_m
    core = sim.leader
    if not isinstance(core, VirtualLeader):
        g = core.model.gravity_mps2
        lc[L_K1], lc[L_K2], lc[L_A1], lc[L_A2] = core.gains.k1, core.gains.k2, core.gains.alpha1, core.gains.alpha2
        lc[L_DRAG:L_DRAG + 3] = core.model.drag_per_s
        lc[L_G], lc[L_MASS], lc[L_YAW_D] = g, core.model.mass_kg, core.yaw_d_rad
        a_max, a_z_min, tan_tilt, limited = limit_constants(core.profile, g)
        lc[L_A_MAX], lc[L_AZ_MIN], lc[L_TAN_TILT], lc[L_LIMITED] = a_max, a_z_min, tan_tilt, float(limited)
    return lc


class PackedRun:
    """Every array ``run_steps`` reads and writes for one run of ``n_rec`` outer steps."""

    def __init__(self, scenario, n_rec: int, chunk_steps: int) -> None:
        sim = ReferenceSimulator(scenario)
        s = self.scenario = scenario
        self.n_rec = K = n_rec
        cores = sim.followers
        N = len(cores)
        A = N + 1
        self.labels = np.array([0] + [c.label for c in cores], dtype=np.int64)
        agent = {int(l): a for a, l in enumerate(self.labels)}
        self.virtual = isinstance(sim.leader, VirtualLeader)
        self.emulated = not s.network.clean
        pipelined = s.exchange.kind == "pipelined"
        dt = sim.dt_outer_s
        D = max(len(c.neighbour_labels) for c in cores)
        M = cores[0]._plans.shape[2]
        P = cores[0]._plan_size
        edges = [(j, c.label) for c in cores for j in c.neighbour_labels]
        lag = max_lag_steps(s.network, edges, dt) if self.emulated else 0
        L = lag + RING_SPARE_STEPS + 1
        self.cfg = np.zeros(G_SIZE)
        cfg = self.cfg
        cfg[G_DT], cfg[G_N_INNER], cfg[G_VIRTUAL] = dt, sim.n_inner, float(self.virtual)
        cfg[G_EMULATED], cfg[G_PIPELINED] = float(self.emulated), float(pipelined)
        cfg[G_TIMEOUT] = s.neighbour_timeout_s
        cfg[G_HAS_MARGIN] = float(s.readmit_margin_m is not None)
        cfg[G_MARGIN] = s.readmit_margin_m if s.readmit_margin_m is not None else 0.0
        cfg[G_DEGREE_CAP], cfg[G_MAX_LAG] = s.position.degree_cap, lag
        self.lc = leader_constants(sim)
        offsets = s.offsets()
        self.offsets = np.array([offsets[int(l)] for l in self.labels], dtype=float)
        # The followers' cores: constants, per-neighbour columns, state, inbox, pipelined memory.
        self.fc = np.array([c._c for c in cores])
        self.deg = np.array([len(c.neighbour_labels) for c in cores], dtype=np.int64)
        self.nbc = np.zeros((N, D, cores[0]._nbc.shape[1]))
        self.nbw = np.zeros((N, D))
        self.nb_agent = np.zeros((N, D), dtype=np.int64)
        self.rows = np.zeros((N, D, ROW_SIZE))
        self.plans = np.zeros((N, D, CHANNELS, M, 3))
        self.memory = np.array([c._memory for c in cores])
        self.pipe = np.zeros((N, PIPE_SIZE))
        self.lidx = np.array([int(c._c[C_LEADER]) for c in cores], dtype=np.int64)
        self.core_in = np.ones((N, D), dtype=bool)
        # The inner loops: constants and states (the leader's row unused when it is virtual).
        self.ic = np.zeros((A, sim.inner[cores[0].label]._constants.shape[0]))
        self.istate = np.zeros((A, INNER_STATE_SIZE))
        winds = any(loop.wind is not None for loop in sim.inner.values())
        self.wind = np.zeros((A, K if winds else 0, 3))  # (A, 0, 3): none to read
        self.has_wind = np.zeros(A, dtype=bool)
        self.sens = np.zeros((A, K if any(m is not None for m in sim.sensors.values()) else 0, 9))
        self.has_sens = np.zeros(A, dtype=bool)
        for label, loop in sim.inner.items():
            a = agent[label]
            self.ic[a] = loop._constants
            self.istate[a] = loop._s
            if loop.wind is not None:
                self.has_wind[a] = True
                self.wind[a] = wind_samples(loop.wind, K)
        # Step -1, by the general loop's own objects: every agent's initial publication.
        self.ring = np.zeros((L, A, ROW_SIZE))
        self.ring_plan = np.zeros((L, A, P))
        msg0 = sim.leader.message(-1, 0.0) if self.virtual else sim.leader.step(-1, 0.0, *sim.measured(0, 0)[:2]).message
        self.ring[0, 0] = (msg0.t_s, *msg0.flat)
        for i, c in enumerate(cores):
            p, v, _ = sim.measured(c.label, 0)
            msg = c.initial_message(0.0, p, v)
            self.ring[0, i + 1] = (msg.t_s, *msg.flat)
            self.ring_plan[0, i + 1] = msg.plan
            d = self.deg[i]
            self.nbc[i, :d] = c._nbc
            self.nbw[i, :d] = c.weights
            self.nb_agent[i, :d] = [agent[j] for j in c.neighbour_labels]
        self.fstate = np.array([c._state for c in cores])
        for label, sensor in sim.sensors.items():  # after step -1, which read their sample 0
            if sensor is not None:
                self.has_sens[agent[label]] = True
                self.sens[agent[label]] = sensor_errors(sensor, K)
        assert self.fstate.shape[1] == STATE_SIZE and self.istate.shape[1] == INNER_STATE_SIZE
        # The network: each edge's arrivals, what each receiver holds, the trust, its changes.
        self.arrival = np.zeros((N, D, K if self.emulated else 0), dtype=np.int64)
        if self.emulated:
            for i, c in enumerate(cores):
                for q, j in enumerate(c.neighbour_labels):
                    self.arrival[i, q] = edge_arrivals(s.network, j, c.label, dt, K)
        self.newest_step = np.full((N, D), NO_STEP, dtype=np.int64)
        self.newest_row = np.zeros((N, D, ROW_SIZE))
        self.newest_plan = np.zeros((N, D, P))
        self.trusted = np.zeros((N, D), dtype=bool)
        self.seen = np.zeros((N, D), dtype=bool)
        self.changes = np.zeros((N * D * chunk_steps if self.emulated else 0, T_SIZE))
        self.n_changes = np.zeros(1, dtype=np.int64)
        self.change_log: list[np.ndarray] = []
        # The records: planes of what RunRecord holds, each (K, N, 3) or (K, 3), which it takes as
        # they are (no copy: for 50 followers a copy was some 30 MB a run, its pages faulted in).
        self.rec_pva = np.zeros((3, K, N, 3))  # the followers' p, v, att
        self.rec_att_d = np.zeros((K, N, 3))
        self.rec_thrust = np.zeros((K, N))
        self.rec_sat = np.zeros((K, N), dtype=bool)
        self.rec_est = np.zeros((2, K, N, 3))  # xhat, vhat
        self.rec_leader = np.zeros((2, K, 3))  # the leader's p, v
        self.noisy = bool(self.has_sens.any())
        self.rec_meas = np.zeros((3, K if self.noisy else 0, N, 3))  # measured p, v, att
        self.dt_s = dt

    def arguments(self) -> tuple:
        """``run_steps``' arrays after k0, k1, in its order."""
        return (self.cfg, self.lc, self.labels, self.offsets, self.fc, self.nbc, self.nbw, self.nb_agent, self.deg,
                self.lidx, self.fstate, self.rows, self.plans, self.memory, self.pipe, self.core_in, self.ic,
                self.istate, self.wind, self.has_wind, self.sens, self.has_sens, self.ring, self.ring_plan,
                self.arrival, self.newest_step, self.newest_row, self.newest_plan, self.trusted, self.seen,
                self.changes, self.n_changes, self.rec_pva, self.rec_att_d, self.rec_thrust, self.rec_sat,
                self.rec_est, self.rec_leader, self.rec_meas)

    def drain_changes(self) -> None:
        """Keep the trust changes the last span logged, and empty the buffer for the next."""
        n = int(self.n_changes[0])
        if n:
            self.change_log.append(self.changes[:n].copy())
            self.n_changes[0] = 0

    def record(self) -> RunRecord:
        """The RunRecord of the general loop, from the arrays (ReferenceSimulator.run's ending)."""
        s, K = self.scenario, self.n_rec
        followers = [int(l) for l in self.labels[1:]]
        t_axis = np.arange(K) * self.dt_s
        meas = (None, None, None)
        if self.noisy:
            for n in range(len(followers)):
                if not self.has_sens[n + 1]:
                    self.rec_meas[:, :, n] = self.rec_pva[:, :, n]
            meas = tuple(self.rec_meas)
        pva, est, leader = self.rec_pva, self.rec_est, self.rec_leader
        record = RunRecord(s, t_axis, tuple(followers), leader[0], leader[1], pva[0], pva[1], pva[2], self.rec_att_d,
                           self.rec_thrust, self.rec_sat, est[0], est[1], p_meas_m=meas[0], v_meas_mps=meas[1],
                           att_meas_rad=meas[2])
        if self.emulated:
            record.extra["messages_lost"] = {str(l): lost_counts(self.arrival[n, :self.deg[n]])
                                             for n, l in enumerate(followers)}
            log = np.concatenate(self.change_log) if self.change_log else np.zeros((0, T_SIZE))
            order = np.argsort(log[:, T_FOLLOWER], kind="stable")  # per follower, then in time
            timeout = s.neighbour_timeout_s
            changes = [(int(r[T_STEP]) * self.dt_s, followers[int(r[T_FOLLOWER])], int(r[T_NEIGHBOUR]),
                        bool(r[T_TRUSTED]), reason_text(int(r[T_REASON]), float(r[T_VALUE]), timeout))
                       for r in log[order]]
            counts = np.bincount(log[:, T_FOLLOWER].astype(np.int64), minlength=len(followers))
            record.extra["neighbour_changes"] = {str(l): int(counts[n]) for n, l in enumerate(followers)}
            record.extra["trust_changes"] = changes
        return record

