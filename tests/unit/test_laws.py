"""The control laws: sig (14), exact-step decay (15), observer (10)-(14), position law (19)-(23)
with +g, thrust and attitude (34), actuator limits, attitude law (36)-(40), differentiator."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agents.attitude import AttitudeController, AttitudeGains
from agents.differentiator import DifferentiatorParams, FiniteTimeDifferentiator
from agents.finite_time import finite_time_decay_rate, finite_time_exponent, sig, sig_scalar
from agents.frames import rotation_from_euler
from agents.graph import Graph
from agents.observer import ObserverGains, consensus_rate
from agents.position import PositionGains, position_command
from agents.thrust_attitude import IDEAL, REALISTIC, desired_thrust_attitude, limit_command
from sim.inner_loop import InnerLoop
from sim.vehicle import VehicleInput, VehicleParams, VehicleState, state_derivative

PARAMS = VehicleParams()
G = PARAMS.gravity_mps2
DRAG = np.array([PARAMS.drag_x_kgps, PARAMS.drag_y_kgps, PARAMS.drag_z_kgps]) / PARAMS.mass_kg
PAPER = Graph.from_edges(3, [[0, 1], [1, 2], [2, 1], [1, 3], [3, 1], [2, 3], [3, 2]])
OFFSETS = {0: np.zeros(3),
           1: np.array([0.0, 0.0, 10.0]),
           2: 10.0 * np.array([math.cos(7 * math.pi / 6), 0.0, math.sin(7 * math.pi / 6)]),
           3: 10.0 * np.array([math.cos(-math.pi / 6), 0.0, math.sin(-math.pi / 6)])}

finite = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)
ALPHA = finite(0.05, 0.95)
vec3 = lambda lo, hi: st.lists(finite(lo, hi), min_size=3, max_size=3).map(np.array)


def rng_from(seed):
    return np.random.default_rng(seed)


# --- sig -------------------------------------------------------------------------------------

@given(finite(-1e3, 1e3), ALPHA)
def test_sig_is_odd_and_has_magnitude_abs_x_to_the_alpha(x, a):
    assert sig(-x, a) == -sig(x, a)
    assert abs(float(sig(x, a))) == pytest.approx(abs(x) ** a, rel=1e-14, abs=0)
    assert np.sign(sig(x, a)) == np.sign(x)
    assert sig_scalar(x, a) == pytest.approx(float(sig(x, a)), rel=1e-15, abs=0)


@given(ALPHA)
def test_sig_of_zero_is_zero(a):
    assert sig(0.0, a) == 0.0
    assert sig_scalar(0.0, a) == 0.0
    assert sig_scalar(-0.0, a) == 0.0


@given(finite(-1e3, 1e3), finite(-1e3, 1e3), ALPHA)
def test_sig_is_monotone(x, y, a):
    lo, hi = min(x, y), max(x, y)
    assert sig(lo, a) <= sig(hi, a)
    if hi - lo > 1e-9 * max(1.0, abs(hi), abs(lo)):
        assert sig(lo, a) < sig(hi, a)


def test_sig_is_elementwise_with_per_axis_exponents():
    x = np.array([-8.0, 0.0, 27.0])
    np.testing.assert_allclose(sig(x, np.array([1 / 3, 0.5, 1 / 3])), [-2.0, 0.0, 3.0], rtol=1e-14)


def test_paired_exponent_is_2a_over_1_plus_a():
    assert finite_time_exponent(0.7) == pytest.approx(1.4 / 1.7, rel=1e-15)


# --- finite_time_decay_rate ------------------------------------------------------------------

@given(vec3(-100, 100), finite(0.1, 50), ALPHA)
def test_decay_rate_without_dt_is_minus_eta_sig(x, eta, a):
    expected = -eta * np.sign(x) * np.abs(x) ** a
    np.testing.assert_allclose(finite_time_decay_rate(x, eta, a, None), expected, rtol=1e-14, atol=0)
    np.testing.assert_allclose(finite_time_decay_rate(x, eta, a, 0.0), expected, rtol=1e-14, atol=0)


def settling_time_eq15(x0, eta, a):
    """t* of (15): V^(1 - abar) / (etabar (1 - abar)), V = x0^2/2, abar = (1+a)/2, etabar = eta 2^abar."""
    abar = (1.0 + a) / 2.0
    etabar = eta * 2.0 ** abar
    return (0.5 * x0 * x0) ** (1.0 - abar) / (etabar * (1.0 - abar))


@given(finite(-10, 10), finite(0.5, 20), ALPHA)
def test_settling_time_eq15_equals_abs_x0_power_over_eta(x0, eta, a):
    assume(abs(x0) > 1e-3)
    assert settling_time_eq15(x0, eta, a) == pytest.approx(abs(x0) ** (1 - a) / (eta * (1 - a)), rel=1e-12)


@given(finite(-10, 10), finite(0.5, 20), ALPHA, st.integers(3, 150), finite(0.05, 0.95))
def test_stepping_with_decay_rate_follows_exact_solution_and_stops_at_eq15_time(x0, eta, a, k_steps, frac):
    """x_{k+1} = x_k + dt rate(x_k, dt) is the exact solution of x' = -eta sig^a(x) sampled at k dt:
    |x(t)|^(1-a) = |x0|^(1-a) - (1-a) eta t, reaching 0 at t* of (15) and staying there."""
    assume(abs(x0) > 1e-3)
    t_star = settling_time_eq15(x0, eta, a)
    dt = t_star / (k_steps + frac)  # t* falls strictly inside step k_steps + 1
    x = x0
    for k in range(1, k_steps + 1):
        x = x + dt * float(finite_time_decay_rate(x, eta, a, dt))
        exact = math.copysign((abs(x0) ** (1 - a) - (1 - a) * eta * k * dt) ** (1 / (1 - a)), x0)
        assert x == pytest.approx(exact, rel=1e-8, abs=1e-12 * abs(x0))
        if abs(exact) > 1e-12 * abs(x0):  # not there before t* (where x is still representable)
            assert x != 0.0 and math.copysign(1.0, x) == math.copysign(1.0, x0)
    for _ in range(5):  # at and after t*: zero (up to the rounding of x + dt (-x / dt))
        x = x + dt * float(finite_time_decay_rate(x, eta, a, dt))
        assert abs(x) <= 1e-15 * abs(x0)


def test_decay_rate_is_vectorised_per_axis_and_never_overshoots():
    x = np.array([1.0, -0.5, 1e-6])
    eta = np.array([10.0, 5.0, 10.0])
    a = np.array([0.7, 0.5, 0.5])
    rate = finite_time_decay_rate(x, eta, a, 0.01)
    x1 = x + 0.01 * rate
    assert np.all(np.sign(x1) * np.sign(x) >= 0.0)
    assert np.all(np.abs(x1) < np.abs(x))
    assert x1[2] == pytest.approx(0.0, abs=1e-20)  # settled inside the step
    for k in range(3):
        xk = x[k] + 0.01 * float(finite_time_decay_rate(x[k], eta[k], a[k], 0.01))
        assert x1[k] == pytest.approx(xk, rel=1e-15, abs=1e-300)


# --- observer (10)-(14) ----------------------------------------------------------------------

OBS = ObserverGains(eta=(10.0, 7.0, 3.0), alpha=(0.7, 0.5, 0.9))


@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_observer_rate_satisfies_eq13_for_any_neighbour_rates(seed, n):
    rng = rng_from(seed)
    own = rng.normal(size=3) * 5
    weights = rng.uniform(0.2, 2.0, size=n)
    values = rng.normal(size=(n, 3)) * 5
    rates = rng.normal(size=(n, 3)) * 5
    rate = consensus_rate(own, weights, values, rates, OBS)
    delta = weights @ (own[None, :] - values)
    lhs = weights @ (rate[None, :] - rates)  # sum_j a_ij (xhat_i' - xhat_j')
    rhs = -np.array(OBS.eta) * np.sign(delta) * np.abs(delta) ** np.array(OBS.alpha)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)
    # With the step given, the sig term is the exact-step mean of (14).
    rate_dt = consensus_rate(own, weights, values, rates, OBS, 0.01)
    np.testing.assert_allclose(weights @ (rate_dt[None, :] - rates),
                               finite_time_decay_rate(delta, OBS.eta, OBS.alpha, 0.01), rtol=1e-12, atol=1e-12)


def test_observer_with_no_neighbour_raises():
    with pytest.raises(ValueError, match="neighbour"):
        consensus_rate(np.zeros(3), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), OBS)


def _true_observer_rates(graph, xhat, x0, v0, gains):
    """Solve the implicit network (10): H xhat' = A0 1 v0 - eta sig(Delta), Delta = H (xhat - 1 x0)."""
    h = graph.h
    delta = h @ (xhat - x0[None, :])
    rhs = graph.adjacency[1:, 0][:, None] * v0[None, :] - np.array(gains.eta) * sig(delta, np.array(gains.alpha))
    return np.linalg.solve(h, rhs), delta


def _neighbour_rows(graph, i, leader_row, rows):
    nb = graph.neighbours(i)
    labels = sorted(nb)
    weights = np.array([nb[j] for j in labels])
    pick = lambda j: leader_row if j == 0 else rows[j - 1]
    return labels, weights, pick


@given(st.integers(0, 2**32 - 1))
def test_observer_true_rates_are_a_fixed_point_and_give_eq14_on_the_paper_graph(seed):
    rng = rng_from(seed)
    x0, v0 = rng.normal(size=3) * 5, rng.normal(size=3)
    xhat = x0[None, :] + rng.normal(size=(3, 3))
    xdot, delta = _true_observer_rates(PAPER, xhat, x0, v0, OBS)
    for i in (1, 2, 3):
        labels, weights, _ = _neighbour_rows(PAPER, i, None, None)
        vals = np.array([x0 if j == 0 else xhat[j - 1] for j in labels])
        rates = np.array([v0 if j == 0 else xdot[j - 1] for j in labels])
        # Delta_i of (14) is row i of H (xhat - 1 x0), as (16) says.
        np.testing.assert_allclose(weights @ (xhat[i - 1][None, :] - vals), delta[i - 1], atol=1e-12)
        np.testing.assert_allclose(consensus_rate(xhat[i - 1], weights, vals, rates, OBS), xdot[i - 1],
                                   rtol=1e-10, atol=1e-10)
    # (14): Delta' = H (xhat' - 1 v0) = -eta sig^a(Delta), per axis.
    np.testing.assert_allclose(PAPER.h @ (xdot - v0[None, :]),
                               -np.array(OBS.eta) * sig(delta, np.array(OBS.alpha)), rtol=1e-10, atol=1e-10)


def test_observer_on_the_leader_state_stays_on_it():
    x0, v0 = np.array([0.0, 5.0, 0.0]), np.array([1.0, 0.0, 1.0])
    rate = consensus_rate(x0.copy(), np.array([1.0, 1.0]), np.array([x0, x0]), np.array([v0, v0]), OBS)
    np.testing.assert_array_equal(rate, v0)


# --- position law (19)-(21) closed with the plant: the error system (23) ---------------------

POS = PositionGains(k1=10.0, k2=8.0, alpha1=0.6)


def _commands(p, v, phat, vhat, vhat_rate, x0, v0):
    """position_command for followers 1..3 of the paper graph (rows 0..2)."""
    out = []
    for i in (1, 2, 3):
        nb = PAPER.neighbours(i)
        labels = sorted(nb)
        w = np.array([nb[j] for j in labels])
        sel = lambda arr, lead: np.array([lead if j == 0 else arr[j - 1] for j in labels])
        out.append(position_command(POS, w, phat[i - 1], vhat[i - 1], vhat_rate[i - 1], p[i - 1], v[i - 1],
                                    OFFSETS[i], sel(phat, x0), sel(vhat, v0), sel(p, x0), sel(v, v0),
                                    np.array([OFFSETS[j] for j in labels]), DRAG, G))
    return np.array(out)


def _plant_acceleration(u, v, yaw_d):
    """v' from (4) with thrust and attitude from (34): what the vehicle really does with u."""
    thrust, att = desired_thrust_attitude(u, yaw_d, PARAMS.mass_kg)
    x = np.concatenate([np.zeros(3), v, att, np.zeros(3)])
    return state_derivative(x, VehicleInput(thrust, (0.0, 0.0, 0.0)), PARAMS)[3:6]


def _eq23_rhs(e, ev):
    """-sum_j a_ij [k1 sig^a1(e_i - e_j) + k2 sig^a2(ev_i - ev_j)], e_0 = ev_0 = 0."""
    out = np.zeros((3, 3))
    for i in (1, 2, 3):
        for j, a in PAPER.neighbours(i).items():
            ej = np.zeros(3) if j == 0 else e[j - 1]
            evj = np.zeros(3) if j == 0 else ev[j - 1]
            out[i - 1] -= a * (POS.k1 * sig(e[i - 1] - ej, POS.alpha1) + POS.k2 * sig(ev[i - 1] - evj, POS.alpha2))
    return out


@given(st.integers(0, 2**32 - 1), finite(-math.pi, math.pi))
def test_position_law_closed_with_plant_gives_error_dynamics_eq23_exact_observer(seed, yaw_d):
    rng = rng_from(seed)
    x0, v0, a0 = rng.normal(size=3) * 5, rng.normal(size=3) * 2, rng.normal(size=3)
    p = x0[None, :] + np.array([OFFSETS[i] for i in (1, 2, 3)]) + rng.normal(size=(3, 3)) * 3
    v = v0[None, :] + rng.normal(size=(3, 3)) * 2
    phat, vhat = np.tile(x0, (3, 1)), np.tile(v0, (3, 1))  # the observer has converged
    # The observer's own rates in that state: xhat' = v0 and vhat' = a0 (docs/design/departures.md item 4).
    phat_rate, vhat_rate = np.zeros((3, 3)), np.zeros((3, 3))
    for i in (1, 2, 3):
        labels = sorted(PAPER.neighbours(i))
        w = np.ones(len(labels))
        phat_rate[i - 1] = consensus_rate(phat[i - 1], w, np.tile(x0, (len(w), 1)), np.tile(v0, (len(w), 1)), OBS)
        vhat_rate[i - 1] = consensus_rate(vhat[i - 1], w, np.tile(v0, (len(w), 1)), np.tile(a0, (len(w), 1)), OBS)
    np.testing.assert_allclose(phat_rate, np.tile(v0, (3, 1)), atol=1e-14)
    np.testing.assert_allclose(vhat_rate, np.tile(a0, (3, 1)), atol=1e-14)

    u = _commands(p, v, phat, vhat, vhat_rate, x0, v0)
    v_dot = np.array([_plant_acceleration(u[k], v[k], yaw_d) for k in range(3)])
    # The same from (17) directly.
    np.testing.assert_allclose(v_dot, u - DRAG * v - np.array([0.0, 0.0, G]), rtol=1e-10, atol=1e-10)

    e = phat - p + np.array([OFFSETS[i] for i in (1, 2, 3)])  # (22); = (7) with the exact observer
    ev = vhat - v
    np.testing.assert_allclose(phat_rate - v, ev, atol=1e-12)  # first line of (23)
    np.testing.assert_allclose(vhat_rate - v_dot, _eq23_rhs(e, ev), rtol=1e-9, atol=1e-9)  # second line


@given(st.integers(0, 2**32 - 1))
def test_position_law_gives_eq23_velocity_line_for_unconverged_estimates(seed):
    rng = rng_from(seed)
    x0, v0, a0 = rng.normal(size=3) * 5, rng.normal(size=3) * 2, rng.normal(size=3)
    p = x0[None, :] + rng.normal(size=(3, 3)) * 5
    v = rng.normal(size=(3, 3)) * 2
    phat = x0[None, :] + rng.normal(size=(3, 3))
    vhat = v0[None, :] + rng.normal(size=(3, 3))
    vhat_rate, _ = _true_observer_rates(PAPER, vhat, v0, a0, OBS)
    u = _commands(p, v, phat, vhat, vhat_rate, x0, v0)
    v_dot = u - DRAG * v - np.array([0.0, 0.0, G])  # (17)
    e = phat - p + np.array([OFFSETS[i] for i in (1, 2, 3)])
    np.testing.assert_allclose(vhat_rate - v_dot, _eq23_rhs(e, vhat - v), rtol=1e-9, atol=1e-9)


# Dyadic numbers, so that x_i - x_j and d_i - d_j are exact and every sig argument is exactly 0.
X0_DYADIC = np.array([1.5, -2.25, 4.0])
D_DYADIC = {0: np.zeros(3), 1: np.array([0.0, 0.0, 8.0]), 2: np.array([-4.5, 0.0, -2.5]),
            3: np.array([4.5, 0.0, -2.5])}


def _formation_command(v_common, a0):
    out = []
    for i in (1, 2, 3):
        nb = PAPER.neighbours(i)
        labels = sorted(nb)
        n = len(labels)
        p = X0_DYADIC + D_DYADIC[i]
        out.append(position_command(POS, np.ones(n), X0_DYADIC.copy(), v_common.copy(), a0.copy(), p,
                                    v_common.copy(), D_DYADIC[i], np.tile(X0_DYADIC, (n, 1)),
                                    np.tile(v_common, (n, 1)),
                                    np.array([X0_DYADIC + D_DYADIC[j] for j in labels]),
                                    np.tile(v_common, (n, 1)), np.array([D_DYADIC[j] for j in labels]), DRAG, G))
    return out


def test_zero_error_with_hovering_leader_commands_exactly_plus_g():
    """docs/design/departures.md item 1: (21) printed -g; the hover command must be [0, 0, +g]."""
    for u in _formation_command(np.zeros(3), np.zeros(3)):
        np.testing.assert_array_equal(u, [0.0, 0.0, G])
        # and the plant (4) with (34) then does not move
        np.testing.assert_allclose(_plant_acceleration(u, np.zeros(3), 0.3), 0.0, atol=1e-14)


def test_zero_error_with_cruising_leader_commands_g_plus_drag_plus_leader_acceleration():
    v0, a0 = np.array([1.0, -0.5, 2.0]), np.array([0.25, 0.5, -0.125])
    for u in _formation_command(v0, a0):
        np.testing.assert_allclose(u, a0 + DRAG * v0 + np.array([0.0, 0.0, G]), rtol=0, atol=1e-15)


# --- (34): desired thrust and attitude --------------------------------------------------------

nonzero_u = vec3(-40, 40).filter(lambda u: np.linalg.norm(u) > 1e-6)
# phi_d = arcsin(...) loses about sqrt(eps) of the thrust direction when |phi_d| is near 90 deg
# (u almost along the body's lateral axis): 1e-9 rad elsewhere, ~1.5e-8 rad at worst there.
AXIS_TOL = 5e-8


@given(nonzero_u, finite(-math.pi, math.pi), finite(0.2, 5.0))
def test_desired_thrust_is_m_norm_u_and_thrust_axis_is_parallel_to_u(u, yaw_d, m):
    thrust, att = desired_thrust_attitude(u, yaw_d, m)
    assert thrust == pytest.approx(m * np.linalg.norm(u), rel=1e-14)
    assert att[1] == yaw_d
    axis = rotation_from_euler(att) @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(axis, u / np.linalg.norm(u), atol=AXIS_TOL)
    # (18): u = (T/m) R e_z
    np.testing.assert_allclose(thrust / m * axis, u, rtol=0, atol=AXIS_TOL * np.linalg.norm(u))


@given(nonzero_u, finite(-math.pi, math.pi), finite(-math.pi, math.pi))
def test_desired_tilt_in_the_vehicle_yaw_frame_points_thrust_along_u(u, yaw_d, yaw_now):
    thrust, att = desired_thrust_attitude(u, yaw_d, 1.0, yaw_now)
    assert att[1] == yaw_d
    axis = rotation_from_euler([att[0], yaw_now, att[2]]) @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(axis, u / np.linalg.norm(u), atol=AXIS_TOL)


@given(vec3(-40, 40), finite(-40, 0.0), finite(-math.pi, math.pi))
def test_desired_attitude_for_downward_command_points_thrust_down(u, uz, yaw_d):
    u = np.array([u[0], u[1], uz])
    assume(np.linalg.norm(u) > 1e-6)
    thrust, att = desired_thrust_attitude(u, yaw_d, 1.0)
    axis = rotation_from_euler(att) @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(axis, u / np.linalg.norm(u), atol=AXIS_TOL)
    if uz < 0.0 and np.hypot(u[0], u[1]) < abs(uz):
        assert axis[2] < 0.0


@given(vec3(-40, 40), finite(1e-3, 40), finite(-math.pi, math.pi), finite(0.2, 5.0))
def test_desired_attitude_is_the_papers_arcsin_arctan_when_uz_positive(u, uz, yaw_d, m):
    ux, uy = u[0], u[1]
    thrust, att = desired_thrust_attitude(np.array([ux, uy, uz]), yaw_d, m)
    t_paper = m * math.sqrt(ux * ux + uy * uy + uz * uz)
    phi = math.asin(m * (ux * math.sin(yaw_d) - uy * math.cos(yaw_d)) / t_paper)
    theta = math.atan((ux * math.cos(yaw_d) + uy * math.sin(yaw_d)) / uz)
    assert thrust == pytest.approx(t_paper, rel=1e-14)
    assert att[0] == pytest.approx(theta, abs=1e-9)
    assert att[2] == pytest.approx(phi, abs=1e-9)


@pytest.mark.parametrize("yaw_d", [0.0, 1.0, -2.5])
def test_zero_command_gives_zero_thrust_and_level_attitude(yaw_d):
    thrust, att = desired_thrust_attitude(np.zeros(3), yaw_d, 1.0)
    assert thrust == 0.0
    np.testing.assert_array_equal(att, [0.0, yaw_d, 0.0])


def test_hover_command_gives_weight_and_level_attitude():
    thrust, att = desired_thrust_attitude(np.array([0.0, 0.0, G]), 0.7, PARAMS.mass_kg)
    assert thrust == pytest.approx(PARAMS.weight_n)
    np.testing.assert_allclose(att, [0.0, 0.7, 0.0], atol=1e-15)


# --- actuator limits ---------------------------------------------------------------------------

def _tilt(u):
    return math.atan2(math.hypot(u[0], u[1]), u[2])


@given(vec3(-100, 100))
def test_realistic_limits_bound_thrust_tilt_and_vertical_thrust(u):
    out, saturated = limit_command(u, REALISTIC, G)
    assert np.linalg.norm(out) <= 2.5 * G * (1 + 1e-12)  # T <= 2.5 m g
    assert _tilt(out) <= math.radians(35.0) + 1e-9
    assert out[2] >= 0.1 * G - 1e-12  # T cos(tilt) >= 0.1 m g
    # The horizontal part keeps its direction; it is only shrunk.
    h_in, h_out = math.hypot(u[0], u[1]), math.hypot(out[0], out[1])
    assert h_out <= h_in + 1e-12
    if h_out > 1e-9:
        assert abs(u[0] * out[1] - u[1] * out[0]) <= 1e-9 * h_in * h_out
        assert u[0] * out[0] + u[1] * out[1] > 0.0
    assert saturated == (not np.array_equal(out, u))


@given(finite(0.1 * G, 2.5 * G), finite(0.0, 0.999), finite(-math.pi, math.pi))
def test_realistic_limits_leave_a_command_inside_the_limits_unchanged(uz, frac, direction):
    h_max = min(uz * math.tan(math.radians(35.0)), math.sqrt(max((2.5 * G) ** 2 - uz * uz, 0.0)))
    h = frac * h_max
    u = np.array([h * math.cos(direction), h * math.sin(direction), uz])
    out, saturated = limit_command(u, REALISTIC, G)
    np.testing.assert_array_equal(out, u)
    assert not saturated


@given(vec3(-100, 100), finite(0.1 * G, 2.5 * G))
def test_realistic_limits_keep_vertical_component_when_it_is_in_range(u, uz):
    out, _ = limit_command(np.array([u[0], u[1], uz]), REALISTIC, G)
    assert out[2] == uz


@given(vec3(-1e3, 1e3))
def test_ideal_profile_passes_every_command(u):
    out, saturated = limit_command(u, IDEAL, G)
    np.testing.assert_array_equal(out, u)
    assert not saturated


def test_realistic_limits_examples():
    out, sat = limit_command(np.array([0.0, 0.0, -30.0]), REALISTIC, G)  # pull down: floor
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.1 * G])
    assert sat
    out, sat = limit_command(np.array([3.0, -4.0, 100.0]), REALISTIC, G)  # too much: T_max, no room to tilt
    np.testing.assert_allclose(out, [0.0, 0.0, 2.5 * G], atol=1e-12)
    assert sat
    out, sat = limit_command(np.array([50.0, 0.0, G]), REALISTIC, G)  # too much tilt
    np.testing.assert_allclose(out, [G * math.tan(math.radians(35.0)), 0.0, G], rtol=1e-14)
    assert sat


# --- attitude law (36)-(38) against the plant (35): the error system (40) ----------------------

ATT = AttitudeGains(k3=10.0, k4=10.0, alpha3=0.7)
DIFF = DifferentiatorParams()


def _rk4_linear_factor(c, h):
    """RK4 on w' = b - c w (b held) gives w1 - w0 = h (b - c w0) (1 - ch/2 + (ch)^2/6 - (ch)^3/24)."""
    ch = c * h
    return 1.0 - ch / 2.0 + ch * ch / 6.0 - ch ** 3 / 24.0


def _check_eq40(loop, target, steps, h, rtol, atol):
    c = PARAMS.angular_damping_per_s
    checked = 0
    for _ in range(steps):
        x0 = loop.x
        loop.advance(1)
        x1 = loop.x
        for k in range(3):
            e = (target[k] - x0[6 + k] + math.pi) % (2 * math.pi) - math.pi
            de = -x0[9 + k]  # target constant: its derivatives are 0
            expected = -ATT.k3 * sig_scalar(e, ATT.alpha3) - ATT.k4 * sig_scalar(de, ATT.alpha4)
            att_acc = (x1[9 + k] - x0[9 + k]) / h / _rk4_linear_factor(c[k], h)  # theta'' at t_k, from (35)
            measured = -att_acc  # e'' = theta_d'' - theta'' = -theta''
            assert measured == pytest.approx(expected, rel=rtol, abs=atol)
            checked += 1
    return checked


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_attitude_law_closed_with_plant_gives_eq40_for_a_constant_target(seed):
    """The differentiator starts on the target, so theta_d' and theta_d'' are exactly 0.

    The target is handed to the controller as it is: set_attitude_target moves it by an ulp
    (prev + wrap(target - prev)), and the differentiator's noise floor on that is ~1e-6 rad/s^2,
    which the next test covers."""
    rng = rng_from(seed)
    h = 1e-3
    target = rng.uniform(-0.6, 0.6, size=3)
    start = VehicleState(att_rad=target + rng.uniform(-0.5, 0.5, size=3), att_rate_radps=rng.normal(size=3))
    loop = InnerLoop(PARAMS, ATT, DIFF, VehicleState(att_rad=target), h)
    loop.reset(start)
    loop.controller.set_target(target)
    assert _check_eq40(loop, target, 200, h, rtol=1e-9, atol=1e-10) == 600


def test_attitude_law_gives_eq40_once_the_differentiator_has_settled_on_a_step():
    h = 1e-3
    target = np.array([0.8, -0.9, 0.7])
    loop = InnerLoop(PARAMS, ATT, DIFF, VehicleState(att_rad=[0.0, 0.0, 0.0], att_rate_radps=[0.5, 0.0, -0.5]), h)
    loop.set_attitude_target(target, PARAMS.weight_n)
    loop.advance(200)  # a few 1/R of the differentiator, while the attitude is still off the target
    assert np.max(np.abs(np.array(loop.x[6:9]) - target)) > 0.02
    _check_eq40(loop, target, 100, h, rtol=1e-6, atol=2e-5)


def test_attitude_error_converges_in_finite_time_under_eq40():
    """Theorem 2: the error reaches the tolerance band and stays (well before 5 s)."""
    h = 1e-3
    target = np.array([0.2, 1.0, -0.3])
    loop = InnerLoop(PARAMS, ATT, DIFF, VehicleState(att_rad=target), h)
    loop.reset(VehicleState(att_rad=[0.0, 0.0, 0.0]))
    loop.set_attitude_target(target, PARAMS.weight_n)
    loop.advance(4000)
    np.testing.assert_allclose(loop.x[6:9], target, atol=1e-3)
    np.testing.assert_allclose(loop.x[9:12], 0.0, atol=1e-2)


def test_attitude_controller_wraps_the_yaw_error_the_short_way():
    ctl = AttitudeController(ATT, PARAMS.angular_damping_per_s, PARAMS.inertia_kgm2, DIFF, (0.0, 3.1, 0.0))
    m_th, m_ps, m_ph = ctl.moments((0.0, -3.1, 0.0), (0.0, 0.0, 0.0), 1e-3)
    e = 6.2 - 2 * math.pi  # -0.083: from -3.1 down through -pi to +3.1
    assert m_ps == pytest.approx(PARAMS.inertia_psi_kgm2 * ATT.k3 * sig_scalar(e, ATT.alpha3), rel=1e-12)
    assert m_ps < 0.0
    assert m_th == 0.0 and m_ph == 0.0


def test_inner_loop_turns_yaw_the_short_way_across_pi():
    h = 1e-3
    loop = InnerLoop(PARAMS, ATT, DIFF, VehicleState(att_rad=[0.0, -3.1, 0.0]), h)
    loop.set_attitude_target([0.0, 3.1, 0.0], PARAMS.weight_n)
    psi = []
    for _ in range(300):
        loop.advance(10)
        psi.append(loop.x[7])
    psi = np.array(psi)
    assert psi.max() <= -3.1 + 1e-6  # never turned toward 0 (the long way)
    err = np.angle(np.exp(1j * (3.1 - psi)))
    assert abs(err[-1]) < 1e-3


# --- differentiator ---------------------------------------------------------------------------

def _run_differentiator(t_end, h=1e-3):
    d = FiniteTimeDifferentiator(DifferentiatorParams(), (0.0, 1.0, 0.3))
    rows = []
    for k in range(int(round(t_end / h)) + 1):
        t = k * h
        rates, accels = d.update((math.sin(t), math.cos(t), 0.3), h)  # estimates at t, before the step
        rows.append((t, *rates, *accels))
    return np.array(rows)


def test_differentiator_rate_tracks_cos_within_a_few_percent_after_half_a_second():
    out = _run_differentiator(3.5)
    t = out[:, 0]
    m = t >= 0.5
    np.testing.assert_allclose(out[m, 1], np.cos(t[m]), atol=0.03)   # d/dt sin
    np.testing.assert_allclose(out[m, 2], -np.sin(t[m]), atol=0.03)  # d/dt cos
    np.testing.assert_allclose(out[m, 3], 0.0, atol=1e-6)            # constant


def test_differentiator_acceleration_tracks_minus_sin_within_a_few_percent_away_from_jerk_sign_changes():
    """With exponent b = 0.9 (chosen for the closed loop, see agents/differentiator.py) the
    acceleration estimate is within a few percent except for about 60 ms around the instants
    where the input's third derivative changes sign; there it spikes, boundedly."""
    out = _run_differentiator(6.5)
    t = out[:, 0]
    m = t >= 0.5
    # third derivatives: -cos t (of sin), sin t (of cos): sign changes at pi/2 + k pi and k pi
    near_sin = np.min(np.abs(((t - np.pi / 2) + np.pi / 2) % np.pi - np.pi / 2)[:, None], axis=1) < 0.06
    near_cos = np.min(np.abs((t + np.pi / 2) % np.pi - np.pi / 2)[:, None], axis=1) < 0.06
    np.testing.assert_allclose(out[m & ~near_sin, 4], -np.sin(t[m & ~near_sin]), atol=0.03)  # d2/dt2 sin
    np.testing.assert_allclose(out[m & ~near_cos, 5], -np.cos(t[m & ~near_cos]), atol=0.03)  # d2/dt2 cos
    assert np.abs(out[m, 4] + np.sin(t[m])).max() < 0.8
    assert np.abs(out[m, 5] + np.cos(t[m])).max() < 0.8
    assert (near_sin[m]).mean() < 0.05  # the excluded windows are a small part of the record
    np.testing.assert_allclose(out[m, 6], 0.0, atol=1e-4)

# --- pipelined exchange: a late neighbour's plan is lined up --------------------------------

def test_a_late_neighbours_plan_is_shifted_to_the_current_step():
    from agents.follower import FollowerCore
    from agents.messages import EstimateMessage
    from agents.observer import ObserverExchange
    m, dt = 4, 0.01
    offsets = {0: np.zeros(3), 1: np.zeros(3), 2: np.ones(3)}
    core = FollowerCore(1, {0: 1.0, 2: 1.0}, offsets, PARAMS.nominal(), OBS, POS, IDEAL, 0.0, np.zeros(3), np.zeros(3),
                        True, dt, ObserverExchange("pipelined", m, 0.5))
    plan = np.arange(2 * m * 3, dtype=float).reshape(2, m, 3)  # entries 1..M of each channel
    leader = EstimateMessage(0, 0, 0.0, *[np.zeros(3)] * 7)
    for late_steps, expected_first in ((1, 0), (3, 2)):  # one step old: as published; three: 2 entries on
        t = late_steps * dt
        nb = EstimateMessage(2, 0, 0.0, np.ones(3), *[np.zeros(3)] * 6, plan=tuple(plan.ravel()))
        core.step(late_steps, t, np.zeros(3), np.zeros(3), {0: leader, 2: nb}, 0.0)
        held = core._plans[1]  # neighbour 2 is the second of (0, 2)
        np.testing.assert_array_equal(held[:, 0], plan[:, expected_first])
        np.testing.assert_array_equal(held[:, -1], plan[:, -1])  # the last entry is held
