"""Each disturbance model against its definition: Dryden turbulence (MIL-F-8785C spectra and
variances, from a long seeded run), the rotor lag (63% at the time constant), the drag on the
air-relative velocity, the thrust-constant ratio, and the sensor noise (white, random-walk
bias), all seeded, and a function of (seed, vehicle, sample) alone."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from sim.dryden import FT_M, KNOT_MPS, low_altitude_params, spectrum_lateral, spectrum_longitudinal
from sim.inner_loop import InnerLoop
from sim.random_streams import BLOCK, NormalTable
from sim.sensors import SensorModel, SensorNoise
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindField, WindSpec, wind_from_speed


# --- Dryden turbulence -------------------------------------------------------------------------

def test_low_altitude_intensities_and_scale_lengths_follow_mil_f_8785c():
    # At 1000 ft the low-altitude model meets the isotropic one: L_u = L_v = L_w = 1000 ft, all sigmas equal.
    p = low_altitude_params("moderate", 1000.0 * FT_M, 10.0)
    assert p.scale_m == pytest.approx((1000 * FT_M,) * 3, rel=1e-12)
    assert p.sigma_mps == pytest.approx((0.1 * 30 * KNOT_MPS,) * 3, rel=1e-12)
    # At 20 ft: L_w = h, L_u = h / (0.177 + 0.000823 h)^1.2, sigma_w = 0.1 W20, sigma_u = sigma_w / (...)^0.4
    p = low_altitude_params("severe", 20 * FT_M, 10.0)
    f = 0.177 + 0.000823 * 20
    assert p.scale_m[2] == pytest.approx(20 * FT_M)
    assert p.scale_m[0] == p.scale_m[1] == pytest.approx(20 / f ** 1.2 * FT_M)
    assert p.sigma_mps[2] == pytest.approx(4.5 * KNOT_MPS)
    assert p.sigma_mps[0] == pytest.approx(4.5 * KNOT_MPS / f ** 0.4)
    assert low_altitude_params("light", 20 * FT_M, 10.0).sigma_mps[2] == pytest.approx(1.5 * KNOT_MPS)
    with pytest.raises(ValueError, match="low-altitude"):
        low_altitude_params("light", 1.0, 10.0)


def _welch(x: np.ndarray, dt: float, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD per rad/s (the spectra's convention), Hann-windowed segments averaged."""
    n = len(x) // segments
    w = np.hanning(n)
    seg = x[: n * segments].reshape(segments, n)
    seg = seg - seg.mean(axis=1, keepdims=True)
    p = (np.abs(np.fft.rfft(seg * w, axis=1)) ** 2).mean(axis=0) * dt / (w ** 2).sum()
    return 2.0 * np.pi * np.fft.rfftfreq(n, dt), p / np.pi  # two-sided per Hz -> one-sided per rad/s


@pytest.fixture(scope="module")
def long_gusts():
    # 10^5 s of turbulence at 20 Hz: short scale lengths (5 m up) and a fast airspeed keep the
    # correlation times (L/V: 1.8 s for u, v; 0.25 s for w) short, so the estimates are tight.
    spec = WindSpec((20.0, 0.0, 0.0), "moderate", altitude_m=5.0)
    dt = 0.05
    field = WindField(spec, seed=12, label=2, dt_s=dt)
    return spec.dryden(), dt, field.gusts_uvw(2_000_000)


def test_dryden_variances_match_the_intensities(long_gusts):
    params, _, gusts = long_gusts
    # Sampling error of a variance over T = 1e5 s: sqrt(2 L / (V T)) ~ 0.6% (u, v), 0.2% (w).
    np.testing.assert_allclose(gusts.var(axis=0), np.square(params.sigma_mps), rtol=0.03)
    assert abs(gusts.mean(axis=0)).max() < 0.02 * max(params.sigma_mps)


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["u", "v", "w"])
def test_dryden_spectra_match_the_formulas(long_gusts, axis):
    params, dt, gusts = long_gusts
    sigma, L, V = params.sigma_mps[axis], params.scale_m[axis], params.airspeed_mps
    formula = spectrum_longitudinal if axis == 0 else spectrum_lateral
    omega, psd = _welch(gusts[:, axis], dt, 400)
    a = V / L  # the corner frequency
    for lo, hi in ((0.5 * a, 1.0 * a), (1.0 * a, 2.0 * a), (2.0 * a, 4.0 * a)):
        band = (omega >= lo) & (omega < hi)
        assert band.sum() >= 8
        ratio = psd[band].sum() / formula(omega[band], sigma, L, V).sum()
        assert ratio == pytest.approx(1.0, abs=0.05), (lo, hi, ratio)


def test_dryden_lateral_spectrum_differs_from_the_longitudinal_one(long_gusts):
    """The second-order shape is really there: at the corner Phi_v / Phi_u = 1 / 2 with equal
    sigma and L, and the lateral spectrum's peak sits above zero frequency... measured too."""
    params, dt, gusts = long_gusts
    s, L, V = params.sigma_mps[0], params.scale_m[0], params.airspeed_mps
    a = V / L
    assert spectrum_lateral(a, s, L, V) / spectrum_longitudinal(a, s, L, V) == pytest.approx(1.0)
    assert spectrum_lateral(0.0, s, L, V) / spectrum_longitudinal(0.0, s, L, V) == pytest.approx(0.5)
    omega, pu = _welch(gusts[:, 0], dt, 400)
    _, pv = _welch(gusts[:, 1], dt, 400)
    low = (omega > 0) & (omega < 0.4 * a)
    assert pv[low].sum() / pu[low].sum() == pytest.approx(
        spectrum_lateral(omega[low], s, L, V).sum() / spectrum_longitudinal(omega[low], s, L, V).sum(), rel=0.1)


def test_wind_field_is_a_function_of_seed_label_and_sample_only():
    spec = WindSpec(wind_from_speed(6.0, 225.0), "moderate")
    a, b = WindField(spec, 5, 1, 0.004), WindField(spec, 5, 1, 0.004)
    every = [a.velocity_enu(j) for j in range(3 * BLOCK + 7)]
    for j in range(3 * BLOCK + 7):  # asked twice each: the same numbers
        assert a.velocity_enu(3 * BLOCK + 6) == every[-1]
    sparse = {j: b.velocity_enu(j) for j in (0, 1, 300, 301, 3 * BLOCK + 6)}  # skipping samples changes nothing
    assert all(sparse[j] == every[j] for j in sparse)
    assert WindField(spec, 6, 1, 0.004).velocity_enu(0) != every[0]  # another seed
    assert WindField(spec, 5, 2, 0.004).velocity_enu(0) != every[0]  # another vehicle
    with pytest.raises(ValueError, match="forward"):
        a.velocity_enu(0)


def test_turbulence_axes_follow_the_mean_wind():
    """From the south-west at 8 m/s: the along-wind gusts have sigma_u, the vertical sigma_w,
    and the mean is the wind's."""
    spec = WindSpec(wind_from_speed(8.0, 225.0), "severe", altitude_m=5.0)
    assert spec.mean_enu_mps == pytest.approx((8 / math.sqrt(2), 8 / math.sqrt(2), 0.0))
    field = WindField(spec, 1, 1, 0.05)
    w = np.array([field.velocity_enu(j) for j in range(200_000)])
    along = (w[:, :2] - w[:, :2].mean(axis=0)) @ np.array([1.0, 1.0]) / math.sqrt(2)
    p = spec.dryden()
    np.testing.assert_allclose(w.mean(axis=0), spec.mean_enu_mps, atol=0.15 * p.sigma_mps[0])
    assert along.std() == pytest.approx(p.sigma_mps[0], rel=0.1)
    assert w[:, 2].std() == pytest.approx(p.sigma_mps[2], rel=0.05)


# --- the plant: lag, drag on the air-relative velocity, thrust constant ------------------------

def _loop(params=VehicleParams(), plant=PlantSpec(), wind=None, h=1e-3):
    return InnerLoop(params, AttitudeGains(), DifferentiatorParams(), VehicleState(), h, plant=plant, wind=wind,
                     wind_steps=4)


def test_a_thrust_step_through_the_lag_reaches_63_percent_at_the_time_constant():
    tau = 0.05
    params = VehicleParams(drag_z_kgps=0.0)
    loop = _loop(params, PlantSpec(thrust_lag_s=tau))
    hover = params.weight_n
    assert loop.produced_thrust_n == pytest.approx(hover)  # it spawns hovering
    loop.set_attitude_target((0.0, 0.0, 0.0), 2.0 * hover)  # a step of one weight
    loop.advance(50)  # tau
    assert (loop.produced_thrust_n - hover) / hover == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)
    loop.advance(150)  # 4 tau
    assert (loop.produced_thrust_n - hover) / hover == pytest.approx(1.0 - math.exp(-4.0), abs=1e-12)
    # The plant flies the produced thrust: v_z(t) = integral of (T(t) / m - g) = (T1 - T0) / m (t - tau (1 - e^(-t/tau)))
    t = 0.2
    want = hover / params.mass_kg * (t - tau * (1.0 - math.exp(-t / tau)))
    assert loop.x[5] == pytest.approx(want, rel=1e-9)


def test_without_lag_the_thrust_is_produced_at_once():
    loop = _loop()
    loop.set_attitude_target((0.0, 0.0, 0.0), 15.0)
    loop.advance(1)
    assert loop.produced_thrust_n == 15.0


def test_torques_lag_too():
    """A roll command: with a 50 ms lag the roll rate after 20 ms is far below the lag-free one."""
    fast, slow = _loop(), _loop(plant=PlantSpec(thrust_lag_s=0.05))
    for loop in (fast, slow):
        loop.set_attitude_target((0.0, 0.0, 0.3), 9.8)
        loop.advance(20)
    assert 0.0 < slow.x[11] < 0.5 * fast.x[11]


@pytest.mark.parametrize("ratio", [0.8, 1.25])
def test_the_thrust_constant_ratio_scales_the_produced_thrust(ratio):
    params = VehicleParams(drag_z_kgps=0.0)
    loop = _loop(params, PlantSpec(thrust_constant_ratio=ratio))
    loop.set_attitude_target((0.0, 0.0, 0.0), params.weight_n)
    loop.advance(100)
    assert loop.produced_thrust_n == pytest.approx(ratio * params.weight_n)
    assert loop.x[5] == pytest.approx((ratio - 1.0) * params.gravity_mps2 * 0.1, rel=1e-9)


def test_a_constant_wind_pushes_through_the_drag_on_the_air_relative_velocity():
    """Level, at hover thrust, at rest in a 5 m/s wind from the west: a = k_x w / m along +x
    (linear drag), plus c_q |w| w / m with the quadratic term."""
    params = VehicleParams()
    wind = WindSpec(wind_from_speed(5.0))
    for cq in (0.0, 0.03):
        loop = _loop(params, PlantSpec(drag_quadratic_kgpm=cq), WindField(wind, 0, 1, 0.004))
        loop.set_attitude_target((0.0, 0.0, 0.0), params.weight_n)
        loop.advance(1)
        a_x = loop.x[3] / loop.dt_s
        assert a_x == pytest.approx((params.drag_x_kgps * 5.0 + cq * 25.0) / params.mass_kg, rel=1e-3)
        assert loop.wind_enu_mps == pytest.approx((5.0, 0.0, 0.0))


def test_still_air_through_a_wind_field_is_bit_for_bit_no_wind():
    """v - 0.0 is v: a calm field leaves the loop exactly as it is without one."""
    rng = np.random.default_rng(3)
    init = VehicleState(rng.normal(size=3), rng.normal(size=3), rng.uniform(-0.5, 0.5, 3), rng.normal(size=3))
    calm = InnerLoop(VehicleParams(), AttitudeGains(), DifferentiatorParams(), init, 1e-3,
                     wind=WindField(WindSpec(), 0, 1, 0.004), wind_steps=4)
    bare = InnerLoop(VehicleParams(), AttitudeGains(), DifferentiatorParams(), init, 1e-3)
    for k in range(20):
        att = rng.uniform(-0.4, 0.4, 3)
        for loop in (calm, bare):
            loop.set_attitude_target(att, 9.8 + k * 0.1)
            loop.advance(13)
        assert [v.hex() for v in calm.x] == [v.hex() for v in bare.x]


# --- sensor noise ------------------------------------------------------------------------------

def test_white_noise_has_its_standard_deviation_and_no_memory():
    noise = SensorNoise(pos_m=0.05, vel_mps=0.02, att_rad=0.003)
    model = SensorModel(noise, seed=4, label=1, dt_s=0.004)
    e = np.array([model.error(j) for j in range(60_000)])
    np.testing.assert_allclose(e.std(axis=0), np.repeat([0.05, 0.02, 0.003], 3), rtol=0.02)
    assert abs(e.mean(axis=0) / np.repeat([0.05, 0.02, 0.003], 3)).max() < 0.02
    lag1 = [np.corrcoef(e[:-1, c], e[1:, c])[0, 1] for c in range(9)]
    assert max(map(abs, lag1)) < 0.02
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.02  # axes independent


def test_random_walk_bias_grows_with_the_square_root_of_time():
    """Var(bias_j) = (j + 1) s_b^2 dt, over many vehicles; its increments are white with s_b^2 dt."""
    s_b, dt, j = 0.002, 0.004, 2499  # 10 s
    ends, steps = [], []
    for label in range(400):
        model = SensorModel(SensorNoise(pos_bias_m_per_sqrt_s=s_b), seed=9, label=label, dt_s=dt)
        b = model.bias(j)
        ends.append(b[0:3])
        if label < 4:
            walk = np.array([model.bias(i)[0] for i in range(j + 1, j + 2001)])
            steps.append(np.diff(walk))
    ends = np.concatenate(ends)
    assert ends.var() == pytest.approx((j + 1) * s_b ** 2 * dt, rel=0.1)  # 1200 samples: ~4% standard error
    assert np.concatenate(steps).std() == pytest.approx(s_b * math.sqrt(dt), rel=0.03)
    noise = SensorNoise(pos_bias_m_per_sqrt_s=s_b)
    assert noise.position_level_m(10.0) == pytest.approx(s_b * math.sqrt(10.0))


def test_sensor_errors_depend_on_seed_vehicle_and_sample_not_on_how_often_one_asks():
    noise = SensorNoise(pos_m=0.01, vel_mps=0.01, att_rad=0.01, pos_bias_m_per_sqrt_s=0.001)
    probed, quiet = SensorModel(noise, 3, 2, 0.004), SensorModel(noise, 3, 2, 0.004)
    for _ in range(25):  # the lockstep agent's probes at t = 0, telemetry at wall-clock rates
        first = probed.error(0)
    assert np.array_equal(first, quiet.error(0))
    for j in (1, 2, 3, 700, 701, 5000):
        for _ in range(3):
            probed.error(j)
    assert np.array_equal(probed.error(5000), SensorModel(noise, 3, 2, 0.004).error(5000))
    assert not np.array_equal(SensorModel(noise, 4, 2, 0.004).error(0), first)
    assert not np.array_equal(SensorModel(noise, 3, 1, 0.004).error(0), first)
    with pytest.raises(ValueError, match="forward"):
        probed.error(0)


def test_normal_tables_are_seeded_per_block_without_global_state():
    np.random.seed(1)  # the global generator plays no part
    a = NormalTable(7, 1, 3, 4).row(BLOCK + 5)
    np.random.seed(2)
    b = NormalTable(7, 1, 3, 4).row(BLOCK + 5)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError):
        NormalTable(-1, 1, 3, 4)
