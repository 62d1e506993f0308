"""The plant (4)-(5) of sim/vehicle.py and its RK4 integrator."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.frames import rotation_from_euler
from sim.vehicle import (Rk4Integrator, VehicleInput, VehicleParams, VehicleState,
                         state_derivative)

PARAMS = VehicleParams()


def plain_rk4(x, inp, params, h):
    """Textbook RK4 over the numpy form of (4)-(5), input held over the step."""
    k1 = state_derivative(x, inp, params)
    k2 = state_derivative(x + 0.5 * h * k1, inp, params)
    k3 = state_derivative(x + 0.5 * h * k2, inp, params)
    k4 = state_derivative(x + h * k3, inp, params)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def fast_step(integ, x, inp, h):
    return np.array(integ.step(list(x), inp.thrust_n, *inp.moment_nm, h))


finite = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)
states = st.tuples(
    st.lists(finite(-100, 100), min_size=3, max_size=3),
    st.lists(finite(-20, 20), min_size=3, max_size=3),
    st.lists(finite(-math.pi, math.pi), min_size=3, max_size=3),
    st.lists(finite(-10, 10), min_size=3, max_size=3),
).map(lambda parts: np.concatenate([np.array(p) for p in parts]))
inputs = st.builds(lambda t, m: VehicleInput(t, tuple(m)), finite(0.0, 50.0),
                   st.lists(finite(-1.0, 1.0), min_size=3, max_size=3))
param_sets = st.builds(
    lambda m, j1, j2, j3, kx, kz, kth: VehicleParams(
        mass_kg=m, inertia_theta_kgm2=j1, inertia_psi_kgm2=j2, inertia_phi_kgm2=j3, drag_x_kgps=kx,
        drag_y_kgps=0.5 * kx, drag_z_kgps=kz, damping_theta_kgmps=kth, damping_psi_kgm2ps=2 * kth,
        damping_phi_kgmps=0.5 * kth),
    finite(0.2, 5.0), finite(1e-3, 0.1), finite(1e-3, 0.1), finite(1e-3, 0.1), finite(0.0, 0.5),
    finite(0.0, 0.5), finite(0.0, 0.5))


@given(states, inputs, param_sets, finite(1e-4, 2e-2))
def test_rk4_integrator_matches_plain_rk4_over_state_derivative(x, inp, params, h):
    expected = plain_rk4(x, inp, params, h)
    got = fast_step(Rk4Integrator(params), x, inp, h)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@given(states, inputs)
def test_state_derivative_is_eq4_and_eq5_as_printed(x, inp):
    """(4) and (5) typed from the paper, with R_B->I e_z the third row of (1)."""
    p = PARAMS
    th, ps, ph = x[6:9]
    axis = np.array([math.cos(ph) * math.sin(th) * math.cos(ps) + math.sin(ph) * math.sin(ps),
                     math.cos(ph) * math.sin(th) * math.sin(ps) - math.sin(ph) * math.cos(ps),
                     math.cos(ph) * math.cos(th)])
    v = x[3:6]
    accel = (np.array([0.0, 0.0, -p.mass_kg * p.gravity_mps2]) + inp.thrust_n * axis
             - np.array([p.drag_x_kgps * v[0], p.drag_y_kgps * v[1], p.drag_z_kgps * v[2]])) / p.mass_kg
    w = x[9:12]
    ang = np.array([(-p.damping_theta_kgmps * p.arm_theta_m * w[0] + inp.moment_nm[0]) / p.inertia_theta_kgm2,
                    (-p.damping_psi_kgm2ps * w[1] + inp.moment_nm[1]) / p.inertia_psi_kgm2,
                    (-p.damping_phi_kgmps * p.arm_phi_m * w[2] + inp.moment_nm[2]) / p.inertia_phi_kgm2])
    d = state_derivative(x, inp, p)
    np.testing.assert_allclose(d[0:3], v, atol=0)
    np.testing.assert_allclose(d[3:6], accel, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(d[6:9], w, atol=0)
    np.testing.assert_allclose(d[9:12], ang, rtol=1e-13, atol=1e-12)


@given(finite(-math.pi, math.pi), st.lists(finite(-100, 100), min_size=3, max_size=3))
def test_hover_thrust_at_level_attitude_keeps_vehicle_still(yaw, p0):
    """T = m g, theta = phi = 0 (any yaw), zero velocity and moments: nothing moves."""
    integ = Rk4Integrator(PARAMS)
    x = list(p0) + [0.0, 0.0, 0.0, 0.0, yaw, 0.0, 0.0, 0.0, 0.0]
    x0 = list(x)
    for _ in range(1000):
        x = integ.step(x, PARAMS.weight_n, 0.0, 0.0, 0.0, 1e-3)
    np.testing.assert_allclose(x, x0, rtol=0, atol=1e-12)


def test_thrust_above_weight_at_level_attitude_climbs_straight_up():
    integ = Rk4Integrator(PARAMS)
    x = [0.0] * 12
    for _ in range(100):
        x = integ.step(x, 2.0 * PARAMS.weight_n, 0.0, 0.0, 0.0, 1e-3)
    assert x[2] > 0.0 and x[5] > 0.0
    np.testing.assert_allclose([x[0], x[1], x[3], x[4]], 0.0, atol=1e-15)
    # Without drag the climb would be g t^2 / 2 exactly; drag can only reduce it.
    assert x[2] == pytest.approx(0.5 * PARAMS.gravity_mps2 * 0.1 ** 2, rel=2e-3)
    assert x[2] < 0.5 * PARAMS.gravity_mps2 * 0.1 ** 2


def test_free_fall_with_zero_thrust_accelerates_at_g():
    d = state_derivative(np.zeros(12), VehicleInput(0.0, (0.0, 0.0, 0.0)), PARAMS)
    np.testing.assert_allclose(d[3:6], [0.0, 0.0, -PARAMS.gravity_mps2], atol=0)


def _rk4_error(h, T, x0, inp, x_ref):
    integ = Rk4Integrator(PARAMS)
    x = list(x0)
    for _ in range(int(round(T / h))):
        x = integ.step(x, inp.thrust_n, *inp.moment_nm, h)
    return float(np.max(np.abs(np.array(x) - x_ref)))


def _reference(x0, inp, T, n):
    x = np.array(x0, dtype=float)
    for _ in range(n):
        x = plain_rk4(x, inp, PARAMS, T / n)
    return x


# A tumbling, drifting state: the thrust axis sweeps through large angles over the interval.
X_TUMBLE = [1.0, -2.0, 3.0, 2.0, -1.0, 0.5, 0.4, 1.0, -0.3, 3.0, -2.0, 4.0]
U_TUMBLE = VehicleInput(15.0, (0.02, -0.03, 0.01))


def test_rk4_global_error_is_fourth_order():
    """Halving h over a fixed interval cuts the error by 2^4 = 16."""
    T = 0.8
    x_ref = _reference(X_TUMBLE, U_TUMBLE, T, 6400)
    e1 = _rk4_error(0.04, T, X_TUMBLE, U_TUMBLE, x_ref)
    e2 = _rk4_error(0.02, T, X_TUMBLE, U_TUMBLE, x_ref)
    e3 = _rk4_error(0.01, T, X_TUMBLE, U_TUMBLE, x_ref)
    assert e3 > 1e-11  # well above the reference's own error and rounding
    for ratio in (e1 / e2, e2 / e3):
        assert 13.0 < ratio < 19.0, (e1, e2, e3)


def test_rk4_one_step_error_is_fifth_order_local():
    """One step: local error O(h^5), so halving h cuts it by ~2^5 = 32 (16 per unit time)."""
    errs = []
    for h in (0.08, 0.04, 0.02):
        x_ref = _reference(X_TUMBLE, U_TUMBLE, h, 800)
        errs.append(_rk4_error(h, h, X_TUMBLE, U_TUMBLE, x_ref))
    for ratio in (errs[0] / errs[1], errs[1] / errs[2]):
        assert 26.0 < ratio < 38.0, errs
    # Per unit time (error / h) the same halving is the global factor 16.
    assert 13.0 < (errs[1] / 0.04) / (errs[2] / 0.02) < 19.0


@given(st.tuples(finite(-math.pi, math.pi), finite(-math.pi, math.pi), finite(-math.pi, math.pi)))
def test_rotation_of_4_is_a_proper_rotation(att):
    r = rotation_from_euler(att)  # R_B->I of (4)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(r) - 1.0) < 1e-12


@pytest.mark.parametrize("field,value", [
    ("mass_kg", -1.0),
    ("mass_kg", 0.0),
    ("mass_kg", math.nan),
    ("mass_kg", math.inf),
    ("inertia_psi_kgm2", -1e-3),
    ("gravity_mps2", math.nan),
    ("drag_z_kgps", -0.1),
    ("drag_x_kgps", math.nan),
    ("damping_psi_kgm2ps", -0.02),
    ("arm_phi_m", 0.0),
])
def test_vehicle_params_rejects_bad_value_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        VehicleParams(**{field: value})


def test_vehicle_params_accepts_zero_drag_and_table1_defaults():
    p = VehicleParams(drag_x_kgps=0.0, drag_y_kgps=0.0, drag_z_kgps=0.0, damping_theta_kgmps=0.0)
    assert p.drag_x_kgps == 0.0
    d = VehicleParams()
    assert (d.mass_kg, d.gravity_mps2, d.inertia_theta_kgm2, d.inertia_psi_kgm2) == (1.0, 9.8, 1.466e-2, 2.848e-2)
    assert d.angular_damping_per_s == pytest.approx((0.01 * 0.025 / 1.466e-2, 0.02 / 2.848e-2, 0.01 * 0.025 / 1.466e-2))


@pytest.mark.parametrize("field", ["p_enu_m", "v_enu_mps", "att_rad", "att_rate_radps"])
def test_vehicle_state_rejects_nan_and_wrong_length_naming_the_field(field):
    with pytest.raises(ValueError, match=field):
        VehicleState(**{field: np.array([0.0, math.nan, 0.0])})
    with pytest.raises(ValueError, match=field):
        VehicleState(**{field: np.zeros(2)})


def test_vehicle_state_array_round_trip_and_is_read_only():
    x = np.arange(12.0)
    s = VehicleState.from_array(x)
    np.testing.assert_array_equal(s.as_array(), x)
    with pytest.raises(ValueError):
        s.p_enu_m[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.p_enu_m = np.zeros(3)
