"""The compiled outer loop computes what the numpy composition it replaced computed.

The reference below is the code as it was before ``FollowerCore.step`` and its laws were
written per axis and compiled (the pre-change ``sig``, ``finite_time_decay_rate``,
``consensus_rate``, ``position_command``, ``limit_command``, ``desired_thrust_attitude``,
``commanded_acceleration``, ``EstimateMessage``, ``FollowerCore``, ``Helix.state`` and
``LeaderVehicleCore``), copied here verbatim in substance.

Not bit for bit: the compiled laws take their powers with the C library's pow (as Python's
``**``), the reference with numpy's vectorised power, and the two differ in the last bit
for a few percent of inputs; the reference's ``weights @ rows`` goes through BLAS, whose
fused multiply-adds may differ in the last bit from plain sums. One step is therefore
compared to 1e-12 (relative, and absolute at the inputs' scale); closed runs, where sig^a
near 0 lets such bits grow, to bounds stated at each test. The limits differ in the last
bit too (numba's hypot is the C library's, CPython has its own). Whatever else has no
power in it ((34), the message, the leader's trajectory) is still compared exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from agents.finite_time import finite_time_decay_rate, sig
from agents.follower import FollowerCore, commanded_acceleration
from agents.leader import Helix, LeaderVehicleCore, VirtualLeader
from agents.messages import FIELDS_3, EstimateMessage
from agents.observer import ObserverGains, consensus_rate
from agents.position import PositionGains, position_command
from agents.thrust_attitude import IDEAL, REALISTIC, desired_thrust_attitude, limit_command
from bridge.runs.report import summarize
from bridge.scenario.reader import load_scenario
from sim.reference import ReferenceSimulator
from sim.vehicle import VehicleParams


# ---------------------------------------------------------------- reference (pre-change)

def ref_sig(x, alpha):
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.abs(x) ** alpha


def ref_decay(x, eta, alpha, dt_s):
    x = np.asarray(x, dtype=float)
    eta = np.asarray(eta, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    if not dt_s:
        return -eta * ref_sig(x, alpha)
    a = 1.0 - alpha
    remaining = np.maximum(np.abs(x) ** a - a * eta * dt_s, 0.0)
    return (np.sign(x) * remaining ** (1.0 / a) - x) / dt_s


def ref_consensus_rate(own, weights, neighbour_values, neighbour_rates, gains, dt_s=None):
    total = float(weights.sum())
    if total <= 0.0:
        raise ValueError("a follower observer needs at least one neighbour")
    disagreement = weights @ (own[None, :] - neighbour_values)
    decay = ref_decay(disagreement, gains.eta, gains.alpha, dt_s)
    return (weights @ neighbour_rates + decay) / total


def ref_position_command(gains, weights, p_est_m, v_est_mps, v_est_rate_mps2, p_m, v_mps, offset_m,
                         nb_p_est_m, nb_v_est_mps, nb_p_m, nb_v_mps, nb_offset_m, drag_per_s, gravity_mps2):
    pos_err = (p_est_m - nb_p_est_m) - (p_m - nb_p_m) + (offset_m - nb_offset_m)
    vel_err = (v_est_mps - nb_v_est_mps) - (v_mps - nb_v_mps)
    feedback = weights @ (gains.k1 * ref_sig(pos_err, gains.alpha1) + gains.k2 * ref_sig(vel_err, gains.alpha2))
    u = feedback + v_est_rate_mps2 + drag_per_s * v_mps
    u[2] += gravity_mps2
    return u


def ref_limit_command(u_mps2, profile, gravity_mps2):
    if not profile.limited:
        return u_mps2, False
    a_max = profile.thrust_to_weight_max * gravity_mps2
    a_z_min = max(profile.vertical_thrust_min_ratio * gravity_mps2, 0.0)
    ux, uy, uz = (float(c) for c in u_mps2)
    az = min(max(uz, a_z_min), a_max)
    h = math.hypot(ux, uy)
    h_max = az * math.tan(profile.tilt_max_rad) if profile.tilt_max_rad < math.pi / 2 else math.inf
    if math.isfinite(a_max):
        h_max = min(h_max, math.sqrt(max(a_max * a_max - az * az, 0.0)))
    scale = h_max / h if h > h_max else 1.0
    out = np.array([ux * scale, uy * scale, az])
    return out, (az != uz or scale != 1.0)


def ref_desired_thrust_attitude(u_mps2, yaw_d_rad, mass_kg, yaw_rad=None):
    ux, uy, uz = (float(c) for c in u_mps2)
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if norm < 1e-12:
        return 0.0, np.array([0.0, yaw_d_rad, 0.0])
    frame_yaw = yaw_d_rad if yaw_rad is None else float(yaw_rad)
    c, s = math.cos(frame_yaw), math.sin(frame_yaw)
    wx = ux * c + uy * s
    wy = -ux * s + uy * c
    phi = math.asin(max(-1.0, min(1.0, -wy / norm)))
    theta = math.atan2(wx, uz)
    return mass_kg * norm, np.array([theta, yaw_d_rad, phi])


def ref_commanded_acceleration(u_mps2, v_mps, drag_per_s, gravity_mps2):
    a = u_mps2 - drag_per_s * v_mps
    a[2] -= gravity_mps2
    return a


@dataclass(frozen=True)
class RefMessage:
    label: int
    step: int
    t_s: float
    p_est_m: np.ndarray
    p_est_rate_mps: np.ndarray
    v_est_mps: np.ndarray
    v_est_rate_mps2: np.ndarray
    p_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray

    def __post_init__(self) -> None:
        for name in FIELDS_3:
            arr = np.array(getattr(self, name), dtype=float)  # a copy: the simulator passes views
            assert arr.shape == (3,) and np.all(np.isfinite(arr))
            object.__setattr__(self, name, arr)

    @property
    def flat(self):
        return tuple(np.concatenate([getattr(self, name) for name in FIELDS_3]).tolist())

    def predicted(self, t_s):
        dt = t_s - self.t_s
        return (self.p_est_m + dt * self.p_est_rate_mps, self.v_est_mps + dt * self.v_est_rate_mps2,
                self.p_m + dt * self.v_mps + 0.5 * dt * dt * self.a_mps2, self.v_mps + dt * self.a_mps2)


@dataclass(frozen=True)
class RefOutput:
    thrust_n: float
    att_d_rad: np.ndarray
    message: RefMessage
    u_mps2: np.ndarray
    saturated: bool


class RefFollowerCore:
    def __init__(self, label, neighbours, offsets_m, model, observer, position, profile, yaw_d_rad,
                 p_est0_m, v_est0_mps, predict_neighbours=True, dt_s=None) -> None:
        self.label = label
        self.neighbour_labels = tuple(sorted(neighbours))
        self.weights = np.array([neighbours[j] for j in self.neighbour_labels])
        self.offset_m = np.asarray(offsets_m[label], dtype=float)
        self.nb_offset_m = np.array([offsets_m[j] for j in self.neighbour_labels], dtype=float)
        self.model = model
        self.observer = observer
        self.position = position
        self.profile = profile
        self.yaw_d_rad = float(yaw_d_rad)
        self.predict_neighbours = predict_neighbours
        self.dt_s = dt_s
        self.drag_per_s = np.array(model.drag_kgps) / model.mass_kg
        self.p_est_m = np.array(p_est0_m, dtype=float)
        self.v_est_mps = np.array(v_est0_mps, dtype=float)
        self._rates = (np.zeros(3), np.zeros(3))
        self._t_last = None

    def initial_message(self, t_s, p_m, v_mps):
        self._t_last = t_s
        return RefMessage(self.label, -1, t_s, self.p_est_m, np.zeros(3), self.v_est_mps,
                          np.zeros(3), np.asarray(p_m, float), np.asarray(v_mps, float), np.zeros(3))

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):  # the controller interface (agents/controller.py)
        return self.step(k, t_s, p_m, v_mps, inbox, float(att_rad[1]))

    def step(self, k, t_s, p_m, v_mps, inbox, yaw_rad=None):
        if self._t_last is not None:
            dt = t_s - self._t_last
            self.p_est_m = self.p_est_m + dt * self._rates[0]
            self.v_est_mps = self.v_est_mps + dt * self._rates[1]
        self._t_last = t_s
        rows = []
        for j in self.neighbour_labels:
            msg = inbox[j]
            if self.predict_neighbours:
                pe, ve, p, v = msg.predicted(t_s)
            else:
                pe, ve, p, v = msg.p_est_m, msg.v_est_mps, msg.p_m, msg.v_mps
            rows.append((pe, msg.p_est_rate_mps, ve, msg.v_est_rate_mps2, p, v))
        nb_p_est, nb_p_rate, nb_v_est, nb_v_rate, nb_p, nb_v = [np.array(col) for col in zip(*rows)]
        p_rate = ref_consensus_rate(self.p_est_m, self.weights, nb_p_est, nb_p_rate, self.observer, self.dt_s)
        v_rate = ref_consensus_rate(self.v_est_mps, self.weights, nb_v_est, nb_v_rate, self.observer, self.dt_s)
        u = ref_position_command(self.position, self.weights, self.p_est_m, self.v_est_mps, v_rate,
                                 np.asarray(p_m, float), np.asarray(v_mps, float), self.offset_m,
                                 nb_p_est, nb_v_est, nb_p, nb_v, self.nb_offset_m,
                                 self.drag_per_s, self.model.gravity_mps2)
        u_lim, saturated = ref_limit_command(u, self.profile, self.model.gravity_mps2)
        thrust_n, att_d = ref_desired_thrust_attitude(u_lim, self.yaw_d_rad, self.model.mass_kg, yaw_rad)
        self._rates = (p_rate, v_rate)
        v_mps = np.asarray(v_mps, float)
        accel = ref_commanded_acceleration(u_lim, v_mps, self.drag_per_s, self.model.gravity_mps2)
        msg = RefMessage(self.label, k, t_s, self.p_est_m, p_rate, self.v_est_mps, v_rate,
                         np.asarray(p_m, float), v_mps, accel)
        return RefOutput(thrust_n, att_d, msg, u, saturated)


def ref_helix_state(h: Helix, t_s):
    r, w = h.radius_m, h.rate_radps
    a = w * t_s + h.phase_rad
    s, c = math.sin(a), math.cos(a)
    cx, cy, cz = h.center_m
    p = np.array([cx + r * s, cy + r * c, cz + h.climb_mps * t_s])
    v = np.array([r * w * c, -r * w * s, h.climb_mps])
    acc = np.array([-r * w * w * s, -r * w * w * c, 0.0])
    return p, v, acc


def ref_leader_message(k, t_s, p_m, v_mps, a_mps2):
    return RefMessage(0, k, t_s, p_m, v_mps, v_mps, a_mps2, p_m, v_mps, a_mps2)


class RefVirtualLeader(VirtualLeader):  # the simulator tells the leader kinds apart by class
    def message(self, k, t_s):
        return ref_leader_message(k, t_s, *ref_helix_state(self.trajectory, t_s))


class RefLeaderVehicleCore(LeaderVehicleCore):
    def step(self, k, t_s, p_m, v_mps, yaw_rad=None):
        p_ref, v_ref, a_ref = ref_helix_state(self.trajectory, t_s)
        g = self.model.gravity_mps2
        u = (self.gains.k1 * ref_sig(p_ref - p_m, self.gains.alpha1)
             + self.gains.k2 * ref_sig(v_ref - v_mps, self.gains.alpha2) + a_ref + self.drag_per_s * v_mps)
        u[2] += g
        u_lim, saturated = ref_limit_command(u, self.profile, g)
        thrust_n, att_d = ref_desired_thrust_attitude(u_lim, self.yaw_d_rad, self.model.mass_kg, yaw_rad)
        accel = ref_commanded_acceleration(u_lim, np.asarray(v_mps, float), self.drag_per_s, g)
        msg = ref_leader_message(k, t_s, np.asarray(p_m, float), np.asarray(v_mps, float), accel)
        return RefOutput(thrust_n, att_d, msg, u, saturated)


# ---------------------------------------------------------------- helpers

def assert_outputs_close(new, ref, tol=1e-12):
    """A new OuterOutput against a reference one, to tol (relative, and absolute: every
    quantity here is of order 1 to 100)."""
    assert new.thrust_n == pytest.approx(ref.thrust_n, rel=tol, abs=tol)
    assert new.saturated == ref.saturated
    np.testing.assert_allclose(new.att_d_rad, ref.att_d_rad, rtol=tol, atol=tol)
    np.testing.assert_allclose(new.u_mps2, ref.u_mps2, rtol=tol, atol=tol)
    assert (new.message.label, new.message.step, new.message.t_s) == (ref.message.label, ref.message.step,
                                                                       ref.message.t_s)
    for name in FIELDS_3:
        a, b = getattr(new.message, name), getattr(ref.message, name)
        assert isinstance(a, np.ndarray) and a.shape == (3,) and a.dtype == float
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol, err_msg=name)


MODEL = VehicleParams().nominal()
OBS = ObserverGains()
POS = PositionGains()
CLOSED_RUN_TOL = 1e-12


def random_world(rng, n_followers, weights_kind="unit"):
    """Followers 1..n, each with a random non-empty neighbour set over 0..n (0 = the leader):
    of at most 3 and unit weights ("unit"), any size and unit weights ("unit-many"), any size
    and random weights ("random")."""
    labels = list(range(1, n_followers + 1))
    neighbours = {}
    for i in labels:
        others = [j for j in range(n_followers + 1) if j != i]
        size = int(rng.integers(1, (min(3, len(others)) if weights_kind == "unit" else len(others)) + 1))
        chosen = rng.choice(others, size=size, replace=False)
        neighbours[i] = {int(j): (1.0 if weights_kind != "random" else float(rng.uniform(0.2, 3.0))) for j in chosen}
    offsets = {0: np.zeros(3), **{i: rng.normal(size=3) * 2.0 for i in labels}}
    return labels, neighbours, offsets


def random_message(cls, rng, label, t_s, scale=1.0):
    vecs = [rng.normal(size=3) * scale for _ in FIELDS_3]
    return cls(label, 3, t_s, *vecs)


# ---------------------------------------------------------------- the paper scenario

def _reference_simulator(scenario):
    sim = ReferenceSimulator(scenario)
    s, offsets = scenario, scenario.offsets()
    sim.followers = [
        RefFollowerCore(f.label, s.graph.neighbours(f.label), offsets, f.nominal, s.observer, s.position,
                        s.profile, s.yaw_d_rad, f.observer_p0_m, f.observer_v0_mps, s.predict_neighbours,
                        sim.dt_outer_s)
        for f in s.followers]
    if s.leader_kind == "vehicle":
        sim.leader = RefLeaderVehicleCore(s.trajectory, s.leader.nominal, s.position, s.profile, s.yaw_d_rad)
    else:
        sim.leader = RefVirtualLeader(s.trajectory)
    return sim


# Over a whole run the last-bit differences of the powers grow through sig^a near 0 (measured
# on the paper scenario: 1e-12 m in positions, 1e-9 rad in attitudes, 1e-10 N in thrust); the
# bounds below are 1000 times that, far below anything the tables can see.
RUN_TOL = {"p_m": 1e-9, "p_est_m": 1e-9, "leader_p_m": 1e-9, "v_mps": 1e-7, "v_est_mps": 1e-7,
           "leader_v_mps": 1e-7, "att_rad": 1e-6, "att_d_rad": 1e-6, "thrust_n": 1e-7}


@pytest.mark.parametrize("profile, leader_kind, duration_s", [
    ("ideal", "virtual", None), ("realistic", "virtual", None), ("realistic", "vehicle", 6.0)])
def test_paper_scenario_matches_the_numpy_outer_loop(profile, leader_kind, duration_s):
    s = load_scenario("paper").with_overrides(profile=profile, leader_kind=leader_kind, duration_s=duration_s)
    new = ReferenceSimulator(s).run()
    ref = _reference_simulator(s).run()
    for name, tol in RUN_TOL.items():
        np.testing.assert_allclose(getattr(new, name), getattr(ref, name), rtol=0, atol=tol, err_msg=name)
    np.testing.assert_array_equal(new.saturated, ref.saturated)
    if profile == "realistic":
        assert ref.saturated.any()  # the limits were exercised
    sum_new, sum_ref = summarize(new, 0.0, with_bounds=False), summarize(ref, 0.0, with_bounds=False)
    for key in ("observer_settling_s", "formation_settling_s"):
        assert sum_new[key] == sum_ref[key]
    for label, err in sum_ref["final_position_error_m"].items():
        assert sum_new["final_position_error_m"][label] == pytest.approx(err, rel=1e-6)


# ---------------------------------------------------------------- random inputs

@pytest.mark.parametrize("seed, n_followers, profile, predict, weights_kind", [
    (1, 1, IDEAL, True, "unit"), (2, 3, IDEAL, True, "unit"), (3, 4, REALISTIC, True, "unit"),
    (4, 5, REALISTIC, False, "unit"), (5, 3, IDEAL, True, "random"), (6, 4, REALISTIC, True, "random"),
    (7, 6, REALISTIC, True, "unit-many")])
def test_follower_cores_match_the_reference_over_random_closed_runs(seed, n_followers, profile, predict,
                                                                   weights_kind):
    """Cores stepped on random states, each fed its own messages of the step before: every
    output matches at every step, to CLOSED_RUN_TOL (see the module docstring)."""
    rng = np.random.default_rng(seed)
    labels, neighbours, offsets = random_world(rng, n_followers, weights_kind)
    dt = 0.004
    kwargs = [dict(label=i, neighbours=neighbours[i], offsets_m=offsets, model=MODEL, observer=OBS,
                   position=POS, profile=profile, yaw_d_rad=float(rng.uniform(-1, 1)),
                   p_est0_m=rng.normal(size=3), v_est0_mps=rng.normal(size=3), predict_neighbours=predict,
                   dt_s=dt) for i in labels]
    new = {a["label"]: FollowerCore(**a) for a in kwargs}
    ref = {a["label"]: RefFollowerCore(**a) for a in kwargs}
    helix = Helix(radius_m=float(rng.uniform(1, 10)), rate_radps=float(rng.uniform(0.1, 1)))
    p = {i: rng.normal(size=3) * 5 for i in labels}
    v = {i: rng.normal(size=3) for i in labels}
    inbox_new = {0: VirtualLeader(helix).message(-1, 0.0)}
    inbox_ref = {0: RefVirtualLeader(helix).message(-1, 0.0)}
    for i in labels:
        inbox_new[i] = new[i].initial_message(0.0, p[i], v[i])
        inbox_ref[i] = ref[i].initial_message(0.0, p[i], v[i])
    saturated = 0
    for k in range(60):
        t = k * dt
        out_new = {0: VirtualLeader(helix).message(k, t)}
        out_ref = {0: RefVirtualLeader(helix).message(k, t)}
        for i in labels:
            p[i] = p[i] + dt * v[i] + rng.normal(size=3) * 0.01
            v[i] = v[i] + rng.normal(size=3) * (20.0 if k % 7 == 0 else 0.1)  # kicks to saturate
            yaw = float(rng.uniform(-3, 3)) if k % 3 else None
            a = new[i].step(k, t, p[i].copy(), v[i].copy(), inbox_new, yaw)
            b = ref[i].step(k, t, p[i].copy(), v[i].copy(), inbox_ref, yaw)
            assert_outputs_close(a, b, CLOSED_RUN_TOL)
            saturated += b.saturated
            out_new[i], out_ref[i] = a.message, b.message
        inbox_new, inbox_ref = out_new, out_ref
    if profile is REALISTIC:
        assert saturated > 0


def test_zero_errors_give_exactly_the_feedforward():
    """Everything agreed (estimates, formation, velocities): the same output, and no feedback."""
    offsets = {0: np.zeros(3), 1: np.array([1.0, -2.0, 0.5]), 2: np.array([-1.0, 0.0, 0.0])}
    x0, v0, a0 = np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.5, 1.0]), np.array([0.1, 0.0, -0.2])
    for nb in ({0: 1.0}, {0: 1.0, 2: 1.0}, {2: 1.0}):
        args = (1, nb, offsets, MODEL, OBS, POS, IDEAL, 0.0, x0, v0, True, 0.004)
        new, ref = FollowerCore(*args), RefFollowerCore(*args)
        msgs = {0: (x0, v0, v0, a0, x0, v0, a0),
                2: (x0, v0, v0, a0, x0 + offsets[2], v0, a0)}  # x_j = x_0 + d_j0
        inbox_new = {j: EstimateMessage(j, 0, 0.0, *m) for j, m in msgs.items()}
        inbox_ref = {j: RefMessage(j, 0, 0.0, *m) for j, m in msgs.items()}
        p1 = x0 + offsets[1]
        a = new.step(0, 0.0, p1, v0, inbox_new, 0.0)
        b = ref.step(0, 0.0, p1, v0, inbox_ref, 0.0)
        assert_outputs_close(a, b)
        expected = a0 + new.drag_per_s * v0 + np.array([0.0, 0.0, MODEL.gravity_mps2])
        np.testing.assert_array_equal(a.u_mps2, expected)


@pytest.mark.parametrize("profile", [IDEAL, REALISTIC])
def test_leader_vehicle_core_and_virtual_leader_match_the_reference(profile):
    rng = np.random.default_rng(11)
    helix = Helix(radius_m=4.0, rate_radps=0.3, climb_mps=0.5, phase_rad=0.2, center_m=(1.0, -2.0, 3.0))
    new = LeaderVehicleCore(helix, MODEL, POS, profile, 0.3)
    ref = RefLeaderVehicleCore(helix, MODEL, POS, profile, 0.3)
    for k in range(200):
        t = float(rng.uniform(0, 30))
        p_ref, v_ref, _ = ref_helix_state(helix, t)
        scale = 0.0 if k % 10 == 0 else 10.0 ** rng.uniform(-6, 1.5)  # exactly on the trajectory, or off
        p, v = p_ref + rng.normal(size=3) * scale, v_ref + rng.normal(size=3) * scale
        yaw = float(rng.uniform(-3, 3)) if k % 2 else None
        assert_outputs_close(new.step(k, t, p, v, yaw), ref.step(k, t, p, v, yaw))
        m_new, m_ref = VirtualLeader(helix).message(k, t), RefVirtualLeader(helix).message(k, t)
        for name in FIELDS_3:
            np.testing.assert_array_equal(getattr(m_new, name), getattr(m_ref, name))
        for a, b in zip(helix.state(t), ref_helix_state(helix, t)):
            np.testing.assert_array_equal(a, b)


def test_array_laws_match_the_reference_on_random_inputs():
    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(1, 6))
        unit = trial % 2 == 0 and n <= 3
        w = np.ones(n) if unit else rng.uniform(0.2, 3.0, n)
        scale = 10.0 ** rng.uniform(-8, 2)
        own, vals, rates = rng.normal(size=3) * scale, rng.normal(size=(n, 3)) * scale, rng.normal(size=(n, 3))
        if trial % 5 == 0:
            vals[:] = own  # zero disagreement
        def check(a, b):  # one step: the powers' last bits (module docstring)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * scale)
        for dt in (None, 0.0, 0.004, 0.01):
            check(consensus_rate(own, w, vals, rates, OBS, dt), ref_consensus_rate(own, w, vals, rates, OBS, dt))
        x = rng.normal(size=3) * scale
        x[rng.integers(0, 3)] = 0.0
        eta, alpha = rng.uniform(0.5, 20, 3), rng.uniform(0.1, 0.9, 3)
        for dt in (None, 0.004):
            np.testing.assert_allclose(finite_time_decay_rate(x, eta, alpha, dt), ref_decay(x, eta, alpha, dt),
                                       rtol=1e-12, atol=0)
        np.testing.assert_array_equal(sig(x, 0.7), ref_sig(x, 0.7))
        args = [POS, w] + [rng.normal(size=3) * scale for _ in range(6)] + \
               [rng.normal(size=(n, 3)) * scale for _ in range(5)] + [rng.uniform(0, 0.1, 3), 9.8]
        if trial % 7 == 0:
            args[8], args[9] = args[2] + 0.0, args[3] + 0.0  # nb estimates equal own: only formation terms
        check(position_command(*args), ref_position_command(*args))
        u = rng.normal(size=3) * 10.0 ** rng.uniform(-13, 2.5)
        for profile in (IDEAL, REALISTIC):
            (a, sa), (b, sb) = limit_command(u.copy(), profile, 9.8), ref_limit_command(u.copy(), profile, 9.8)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)  # numba's hypot is the C library's
            assert sa == sb
        for yaw in (None, 0.4):
            (ta, aa), (tb, ab) = desired_thrust_attitude(u, 0.3, 1.2, yaw), ref_desired_thrust_attitude(u, 0.3, 1.2, yaw)
            assert ta == tb
            np.testing.assert_array_equal(aa, ab)
        drag = rng.uniform(0, 0.1, 3)
        np.testing.assert_array_equal(commanded_acceleration(u, args[7], drag, 9.8),
                                      ref_commanded_acceleration(u.copy(), args[7], drag, 9.8))


# ---------------------------------------------------------------- EstimateMessage

def test_message_fields_are_float_arrays_and_predicted_matches_the_reference():
    rng = np.random.default_rng(3)
    for _ in range(100):
        t0, t = float(rng.uniform(0, 10)), float(rng.uniform(0, 10))
        vecs = [rng.normal(size=3) * 10.0 ** rng.uniform(-5, 3) for _ in FIELDS_3]
        new, ref = EstimateMessage(1, 2, t0, *vecs), RefMessage(1, 2, t0, *vecs)
        for name, vec in zip(FIELDS_3, vecs):
            arr = getattr(new, name)
            assert isinstance(arr, np.ndarray) and arr.shape == (3,) and arr.dtype == float
            np.testing.assert_array_equal(arr, vec)
        for a, b in zip(new.predicted(t), ref.predicted(t)):
            assert isinstance(a, np.ndarray) and a.shape == (3,)
            np.testing.assert_array_equal(a, b)
        for a, b in zip(new.predicted_xyz(t), ref.predicted(t)):
            assert a == tuple(b.tolist())
    # also from lists, tuples and integer arrays
    msg = EstimateMessage(0, 0, 0.0, [1, 2, 3], (4.0, 5.0, 6.0), np.arange(3), *[np.zeros(3)] * 4)
    assert msg.p_est_m.dtype == float and msg.xyz[0] == (1.0, 2.0, 3.0) and type(msg.xyz[2][0]) is float


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", FIELDS_3)
def test_message_refuses_non_finite_fields_naming_them(field, bad):
    vecs = {name: np.ones(3) for name in FIELDS_3}
    vecs[field] = np.array([0.0, bad, 1.0])
    with pytest.raises(ValueError, match=field):
        EstimateMessage(label=1, step=0, t_s=0.0, **vecs)
    xyz = tuple(tuple(v.tolist()) for v in vecs.values())
    with pytest.raises(ValueError, match=field):
        EstimateMessage.from_xyz(1, 0, 0.0, xyz)


@pytest.mark.parametrize("value", [np.ones(2), np.ones(4), np.ones((3, 1)), np.ones((1, 3)), [1.0, 2.0], 1.0])
@pytest.mark.parametrize("field", ["p_est_m", "a_mps2"])
def test_message_refuses_wrong_length_fields_naming_them(field, value):
    vecs = {name: np.ones(3) for name in FIELDS_3}
    vecs[field] = value
    with pytest.raises(ValueError, match=field):
        EstimateMessage(label=1, step=0, t_s=0.0, **vecs)


def test_message_refuses_non_finite_time_and_is_immutable():
    vecs = {name: np.ones(3) for name in FIELDS_3}
    with pytest.raises(ValueError, match="t_s"):
        EstimateMessage(label=1, step=0, t_s=math.nan, **vecs)
    msg = EstimateMessage(label=1, step=0, t_s=0.0, **vecs)
    with pytest.raises(AttributeError):
        msg.step = 3
    msg.p_m[0] = 7.0  # a field read is a new array: the message is unchanged
    assert msg.p_m[0] == 1.0
    assert msg == EstimateMessage(label=1, step=0, t_s=0.0, **vecs)
    import pickle
    assert pickle.loads(pickle.dumps(msg)) == msg
