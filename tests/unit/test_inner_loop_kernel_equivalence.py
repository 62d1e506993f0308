"""The scalar-fused inner loop is bit for bit the plain composition it replaced.

The reference below is the code as it was before the inner loop was fused and written
out in scalars (the pre-change ``FiniteTimeDifferentiator.update``,
``AttitudeController.moments``, ``Rk4Integrator.step`` and ``InnerLoop.advance`` loop),
copied here verbatim in substance. Every comparison is exact (``==`` on full states).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeController, AttitudeGains
from agents.differentiator import DifferentiatorParams, FiniteTimeDifferentiator
from sim.inner_loop import InnerLoop
from sim.vehicle import Rk4Integrator, VehicleParams, VehicleState


# ---------------------------------------------------------------- reference (pre-change)

class RefDifferentiator:
    def __init__(self, params: DifferentiatorParams, initial) -> None:
        self._r = params.bandwidth_radps
        self._a1, self._a2, self._a3 = params.gains
        self._b1, self._b2, self._b3 = params.exponents
        self.z1 = list(map(float, initial))
        self.z2 = [0.0, 0.0, 0.0]
        self.z3 = [0.0, 0.0, 0.0]

    def update(self, r, h):
        R = self._r
        R2, R3 = R * R, R * R * R
        a1, a2, a3, b1, b2, b3 = self._a1, self._a2, self._a3, self._b1, self._b2, self._b3
        z1, z2, z3 = self.z1, self.z2, self.z3
        rates, accels = z2[:], z3[:]
        cs = math.copysign
        for c in range(3):
            e = z1[c] - r[c]
            s2 = z2[c] / R
            s3 = z3[c] / R2
            dz3 = -R3 * (a1 * cs(abs(e) ** b1, e) + a2 * cs(abs(s2) ** b2, s2)
                         + a3 * cs(abs(s3) ** b3, s3))
            z1[c] += h * z2[c]
            z2[c] += h * z3[c]
            z3[c] += h * dz3
        return rates, accels


class RefController:
    def __init__(self, gains, damping_per_s, inertia_kgm2, diff, initial_att_rad) -> None:
        self._k3, self._k4, self._a3, self._a4 = gains.k3, gains.k4, gains.alpha3, gains.alpha4
        self._damping = tuple(damping_per_s)
        self._inertia = tuple(inertia_kgm2)
        self._diff = RefDifferentiator(diff, tuple(initial_att_rad))
        self.target = [float(a) for a in initial_att_rad]
        self.rate_ff = None

    def set_target(self, att_d_rad, rate_ff_radps=None) -> None:
        self.target = [float(a) for a in att_d_rad]
        self.rate_ff = None if rate_ff_radps is None else [float(w) for w in rate_ff_radps]

    def moments(self, att_rad, att_rate_radps, h):
        rate_d, accel_d = self._diff.update(self.target, h)
        if self.rate_ff is not None:
            rate_d = self.rate_ff
        k3, k4, a3, a4 = self._k3, self._k4, self._a3, self._a4
        cs, pi, tau = math.copysign, math.pi, 2.0 * math.pi
        out = []
        for c in range(3):
            e = (self.target[c] - att_rad[c] + pi) % tau - pi
            de = rate_d[c] - att_rate_radps[c]
            torque = (k3 * cs(abs(e) ** a3, e) + k4 * cs(abs(de) ** a4, de)
                      + accel_d[c] + self._damping[c] * att_rate_radps[c])
            out.append(self._inertia[c] * torque)
        return out[0], out[1], out[2]


class RefRk4:
    def __init__(self, params: VehicleParams) -> None:
        m = params.mass_kg
        self._inv_m = 1.0 / m
        self._kx = params.drag_x_kgps / m
        self._ky = params.drag_y_kgps / m
        self._kz = params.drag_z_kgps / m
        self._g = params.gravity_mps2
        self._cth, self._cps, self._cph = params.angular_damping_per_s
        self._inv_jth = 1.0 / params.inertia_theta_kgm2
        self._inv_jps = 1.0 / params.inertia_psi_kgm2
        self._inv_jph = 1.0 / params.inertia_phi_kgm2

    def step(self, x, thrust_n, m_theta, m_psi, m_phi, h):
        kx, ky, kz, g = self._kx, self._ky, self._kz, self._g
        cth, cps, cph = self._cth, self._cps, self._cph
        a_t = thrust_n * self._inv_m
        b_th = m_theta * self._inv_jth
        b_ps = m_psi * self._inv_jps
        b_ph = m_phi * self._inv_jph
        sin, cos = math.sin, math.cos
        px, py, pz, vx, vy, vz, th, ps, ph, wth, wps, wph = x
        hh = 0.5 * h

        def accel(vx, vy, vz, th, ps, ph):
            st, ct, sp, cp, sf, cf = sin(th), cos(th), sin(ps), cos(ps), sin(ph), cos(ph)
            cfst = cf * st
            return (a_t * (cfst * cp + sf * sp) - kx * vx,
                    a_t * (cfst * sp - sf * cp) - ky * vy,
                    a_t * cf * ct - g - kz * vz)

        ax1, ay1, az1 = accel(vx, vy, vz, th, ps, ph)
        dth1, dps1, dph1 = b_th - cth * wth, b_ps - cps * wps, b_ph - cph * wph
        vx2, vy2, vz2 = vx + hh * ax1, vy + hh * ay1, vz + hh * az1
        wth2, wps2, wph2 = wth + hh * dth1, wps + hh * dps1, wph + hh * dph1
        ax2, ay2, az2 = accel(vx2, vy2, vz2, th + hh * wth, ps + hh * wps, ph + hh * wph)
        dth2, dps2, dph2 = b_th - cth * wth2, b_ps - cps * wps2, b_ph - cph * wph2
        vx3, vy3, vz3 = vx + hh * ax2, vy + hh * ay2, vz + hh * az2
        wth3, wps3, wph3 = wth + hh * dth2, wps + hh * dps2, wph + hh * dph2
        ax3, ay3, az3 = accel(vx3, vy3, vz3, th + hh * wth2, ps + hh * wps2, ph + hh * wph2)
        dth3, dps3, dph3 = b_th - cth * wth3, b_ps - cps * wps3, b_ph - cph * wph3
        vx4, vy4, vz4 = vx + h * ax3, vy + h * ay3, vz + h * az3
        wth4, wps4, wph4 = wth + h * dth3, wps + h * dps3, wph + h * dph3
        ax4, ay4, az4 = accel(vx4, vy4, vz4, th + h * wth3, ps + h * wps3, ph + h * wph3)
        dth4, dps4, dph4 = b_th - cth * wth4, b_ps - cps * wps4, b_ph - cph * wph4
        h6 = h / 6.0
        return [
            px + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),
            py + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
            pz + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
            vx + h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4),
            vy + h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4),
            vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
            th + h6 * (wth + 2.0 * (wth2 + wth3) + wth4),
            ps + h6 * (wps + 2.0 * (wps2 + wps3) + wps4),
            ph + h6 * (wph + 2.0 * (wph2 + wph3) + wph4),
            wth + h6 * (dth1 + 2.0 * (dth2 + dth3) + dth4),
            wps + h6 * (dps1 + 2.0 * (dps2 + dps3) + dps4),
            wph + h6 * (dph1 + 2.0 * (dph2 + dph3) + dph4),
        ]


class RefInnerLoop:
    """The pre-change InnerLoop: moments on slices of x, then RK4, per step."""

    def __init__(self, params, gains, diff, initial: VehicleState, dt_s) -> None:
        self.dt_s = float(dt_s)
        self._plant = RefRk4(params)
        self._x = [float(v) for v in initial.as_array()]
        self.controller = RefController(gains, params.angular_damping_per_s, params.inertia_kgm2,
                                        diff, tuple(self._x[6:9]))
        self.thrust_n = 0.0

    def advance(self, n_steps: int) -> None:
        x, h, thrust = self._x, self.dt_s, self.thrust_n
        moments, step = self.controller.moments, self._plant.step
        for _ in range(n_steps):
            m_th, m_ps, m_ph = moments(x[6:9], x[9:12], h)
            x = step(x, thrust, m_th, m_ps, m_ph, h)
        self._x = x


# ---------------------------------------------------------------- cases

PARAMS = [VehicleParams(),
          VehicleParams(mass_kg=1.7, drag_x_kgps=0.0, inertia_psi_kgm2=3.1e-2, damping_phi_kgmps=0.03)]
GAINS = [AttitudeGains(), AttitudeGains(k3=6.0, k4=14.0, alpha3=0.55)]
DIFFS = [DifferentiatorParams(), DifferentiatorParams(bandwidth_radps=90.0, exponent=1.0, gains=(1.5, 2.0, 4.0))]


def random_state(rng) -> VehicleState:
    return VehicleState(p_enu_m=rng.uniform(-5, 5, 3), v_enu_mps=rng.uniform(-2, 2, 3),
                        att_rad=rng.uniform(-1.0, 1.0, 3) * np.array([0.6, 3.1, 0.6]),
                        att_rate_radps=rng.uniform(-1.5, 1.5, 3))


def bits(xs) -> list[str]:
    """Exact representation, signed zeros included."""
    return [float(v).hex() for v in xs]


def same_differentiator(loop: InnerLoop, b) -> bool:
    return all(bits(za) == bits(getattr(b, z)) for za, z in zip(loop.differentiator_state, ("z1", "z2", "z3")))


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_fused_inner_loop_is_bit_identical_to_the_plain_composition(seed):
    rng = np.random.default_rng(seed)
    params, gains, diff = PARAMS[seed % 2], GAINS[(seed // 2) % 2], DIFFS[seed % 2 if seed < 4 else 1 - seed % 2]
    h = [1e-3, 2e-3, 5e-4][seed % 3]
    init = random_state(rng)
    loop = InnerLoop(params, gains, diff, init, h)
    ref = RefInnerLoop(params, gains, diff, init, h)
    assert loop.x == ref._x
    total = 0
    for k in range(40):
        # Targets near the current attitude, sometimes across +-pi in yaw, thrust near hover.
        att = np.array(ref._x[6:9]) + rng.normal(0.0, 0.3, 3)
        att[1] += rng.choice([0.0, 0.0, 2.0 * math.pi, -2.0 * math.pi])
        thrust = params.weight_n * rng.uniform(0.6, 1.5)
        ff = rng.normal(0.0, 0.5, 3) if k % 3 == 1 else None  # rate feed-forward set and unset
        loop.controller.set_target(att, ff)
        loop.thrust_n = float(thrust)
        ref.controller.set_target(att, ff)
        ref.thrust_n = float(thrust)
        n = int(rng.integers(0, 120))
        loop.advance(n)
        ref.advance(n)
        total += n
        assert loop.x == ref._x and bits(loop.x) == bits(ref._x), (k, n)
        assert same_differentiator(loop, ref.controller._diff), (k, n)
    assert loop.steps == total
    assert total > 2000
    assert all(math.isfinite(v) for v in loop.x)


def test_fused_inner_loop_through_set_attitude_target_and_reset():
    rng = np.random.default_rng(11)
    params, gains, diff = VehicleParams(), AttitudeGains(), DifferentiatorParams()
    init = random_state(rng)
    loop = InnerLoop(params, gains, diff, init, 1e-3)
    ref = RefInnerLoop(params, gains, diff, init, 1e-3)
    for k in range(30):
        ff = (0.1, -0.2, 0.05) if k % 2 else None
        used = loop.set_attitude_target(rng.uniform(-0.5, 0.5, 3), 9.8 + rng.normal(0.0, 1.0), ff,
                                        keep_branch=bool(k % 4 == 0))
        ref.controller.set_target(used, ff)
        ref.thrust_n = loop.thrust_n
        loop.advance(100)
        ref.advance(100)
        assert loop.x == ref._x and bits(loop.x) == bits(ref._x)
        assert same_differentiator(loop, ref.controller._diff)
        if k == 15:
            s = random_state(rng)
            loop.reset(s)
            ref._x = [float(v) for v in s.as_array()]
            ref.controller.set_target(ref._x[6:9])
            assert loop.x == ref._x


@pytest.mark.parametrize("seed", [20, 21])
def test_public_pieces_are_bit_identical_to_the_reference(seed):
    """moments, update and step on their own, each against its pre-change form."""
    rng = np.random.default_rng(seed)
    params, gains, diff = PARAMS[seed % 2], GAINS[seed % 2], DIFFS[seed % 2]
    att0 = tuple(rng.uniform(-1, 1, 3))
    ctl = AttitudeController(gains, params.angular_damping_per_s, params.inertia_kgm2, diff, att0)
    rctl = RefController(gains, params.angular_damping_per_s, params.inertia_kgm2, diff, att0)
    plant, rplant = Rk4Integrator(params), RefRk4(params)
    d, rd = FiniteTimeDifferentiator(diff, att0), RefDifferentiator(diff, att0)
    for k in range(3000):
        if k % 50 == 0:
            tgt = rng.uniform(-3.2, 3.2, 3)
            ff = rng.normal(0.0, 1.0, 3) if k % 100 == 0 else None
            ctl.set_target(tgt, ff)
            rctl.set_target(tgt, ff)
        att, rate = rng.uniform(-3.5, 3.5, 3), rng.normal(0.0, 1.0, 3)
        if k % 7 == 0:
            att[k % 3], rate[(k + 1) % 3] = ctl.target[k % 3], 0.0  # exact zeros of the errors
        att, rate = att.tolist(), rate.tolist()
        got, want = ctl.moments(att, rate, 1e-3), rctl.moments(att, rate, 1e-3)
        assert got == want and bits(got) == bits(want)
        r = rng.uniform(-2, 2, 3).tolist()
        if k % 11 == 0:
            r[k % 3] = d.z1[k % 3]  # exact zero of z1 - r
        (g2, g3), (w2, w3) = d.update(r, 1e-3), rd.update(r, 1e-3)
        assert bits(g2) == bits(w2) and bits(g3) == bits(w3)
        assert all(bits(getattr(d, z)) == bits(getattr(rd, z)) for z in ("z1", "z2", "z3"))
        x = rng.normal(0.0, 1.0, 12).tolist()
        u = (float(rng.uniform(0, 20)), *rng.normal(0.0, 0.05, 3).tolist())
        got, want = plant.step(x, *u, 1e-3), rplant.step(x, *u, 1e-3)
        assert got == want and bits(got) == bits(want)


# ---------------------------------------------------------------- the kernel's pieces

def test_the_kernels_sig_is_the_copysign_form_bit_for_bit():
    from sim.inner_kernel import sig_pow

    for x in (-2.5, -1e-300, -0.0, 0.0, 1e-300, 0.3, 7.0):
        for b in (0.7, 0.9, 1.0):
            want = math.copysign(abs(x) ** b, x)
            got = sig_pow(x, b)
            assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), (x, b)


def test_the_attitude_moment_wraps_the_error_and_damps_the_rate():
    from sim.inner_kernel import TWO_PI, attitude_moment

    args = (0.0, 0.0, 10.0, 10.0, 0.7, 0.7, 0.0)
    base = attitude_moment(0.3, 0.1, 0.0, 0.0, 0.0, 2.0, *args[2:])
    assert base == pytest.approx(attitude_moment(0.3 + TWO_PI, 0.1, 0.0, 0.0, 0.0, 2.0, *args[2:]), abs=1e-12)
    assert base == pytest.approx(2.0 * 10.0 * 0.2 ** 0.7)  # J k3 sig^a3(e), no rate error, no z3
    assert attitude_moment(0.0, 0.0, 0.0, 0.0, 1.5, 2.0, *args[2:]) == 3.0  # J z3 (the feed-forward)


def test_the_plant_derivatives_hover_and_drag():
    from sim.inner_kernel import plant_derivatives

    g, k = 9.81, 0.25
    hover = plant_derivatives(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                              k, k, k, g, 0.1, 0.1, 0.1, False, 0.0)
    assert hover == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # In a wind w the drag acts on v - w; quadratic drag adds c_q |v - w| (v - w).
    ax, ay, az, *_ = plant_derivatives(0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, 5.0, 0.0,
                                       0.0, k, k, k, g, 0.1, 0.1, 0.1, True, 0.5)
    assert (ax, ay, az) == (pytest.approx(-k * -3.0 - 0.5 * 3.0 * -3.0), 0.0, 0.0)
    *_, dth, dps, dph = plant_derivatives(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, g, 0.5, 0.0, 0.0, 0.0, 0.0,
                                          0.0, k, k, k, g, 0.1, 0.2, 0.3, False, 0.0)
    assert (dth, dps, dph) == (pytest.approx(0.5 - 0.1), pytest.approx(-0.4), pytest.approx(-0.9))
