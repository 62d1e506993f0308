"""The inner loop of one vehicle: plant (4)-(5) and attitude law (36)-(38) at a fixed step.

This is the core of the simulated autopilot and of the reference simulator (the same
object in both). It holds the setpoint it was last given (zero-order hold) and reads
no clock: ``advance(n)`` moves it n steps of ``dt_s``.

The plant is the truth (``params``, sim/vehicle.py, and ``plant``, sim/plant.py); the attitude
law is designed for ``model`` (the laws' nominal vehicle). Beyond (4)-(5), and each off by
default: the drag acts on the air-relative velocity v - w, with the wind w of a ``WindField``
(sampled every ``wind_steps`` inner steps, held between); a thrust-constant ratio scales the
produced thrust and moments; the produced thrust and moments follow the commanded ones through
a first-order lag; a quadratic drag term c_q |v - w| (v - w) adds to the linear one.

``advance`` is the simulator's hot loop (one pass per inner step per vehicle), so it runs
compiled (numba, ``advance_kernel``): the differentiator (Remark 5), the attitude law
(36)-(38) and the RK4 of (4)-(5) fused in one loop over local floats. With every disturbance
off it does exactly the floating-point operations, in the same order, of
``FiniteTimeDifferentiator.update``, ``AttitudeController.moments`` and ``Rk4Integrator.step``
composed, so its states are bit for bit theirs (tests/test_inner_loop_speedup.py holds it to
that): v - 0.0 is v, and x * 1.0 is x.
"""
from __future__ import annotations

import math

import numpy as np

from agents.attitude import AttitudeController, AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import nearest_euler_xyz, wrap_pi
from agents.jit import kernel
from agents.nominal import NominalVehicle
from sim.vehicle import PlantSpec, Rk4Integrator, VehicleParams, VehicleState
from sim.wind import WindField

# The kernel's state vector: x (12) | z1, z2, z3 (9) | target (3) | rate ff (3) | thrust | ff flag
# | wind (3) | lagged thrust and moments (4)
STATE_SIZE = 36
_Z, _TARGET, _FF, _THRUST, _USE_FF, _WIND, _LAG = 12, 21, 24, 27, 28, 29, 32
# The constants after the 31 of the plant, the law, the differentiator and h (c[30]):
# lag flag, e^(-h/tau), (tau/h)(1 - e^(-h/tau)), quadratic-drag flag, c_q / m.
_C_LAG, _C_QUAD = 31, 34
N_CONSTANTS = 36


class InnerLoop:
    """One vehicle: the plant ``params`` (its truth) and ``plant`` (what (4)-(5) leave out: a
    thrust-constant ratio, rotor lag, quadratic drag) in the wind of ``wind`` (None: still air),
    under the attitude law, which is designed for ``model`` (its nominal constants; by default
    exactly the plant's). ``wind_steps``: inner steps per wind sample (the outer period)."""

    def __init__(self, params: VehicleParams, gains: AttitudeGains, diff: DifferentiatorParams,
                 initial: VehicleState, dt_s: float, model: NominalVehicle | None = None,
                 plant: PlantSpec | None = None, wind: WindField | None = None, wind_steps: int = 1) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"inner step dt_s must be positive, got {dt_s}")
        if int(wind_steps) < 1:
            raise ValueError(f"wind_steps must be at least 1, got {wind_steps}")
        self.params = params
        self.model = model or params.nominal()
        self.plant = plant or PlantSpec()
        self.wind = wind
        self.wind_steps = int(wind_steps)
        self.dt_s = float(dt_s)
        self._plant = Rk4Integrator(params)
        x0 = [float(v) for v in initial.as_array()]
        self.controller = AttitudeController(gains, self.model.angular_damping_per_s, self.model.inertia_kgm2,
                                             diff, tuple(x0[6:9]))
        # Fixed at construction: plant coefficients, law gains, differentiator constants, h, then
        # the rotor lag's and quadratic drag's. The thrust-constant ratio scales 1/m and 1/J (the
        # produced thrust and moments); at 1.0 they are the plant's own, to the bit.
        coef = list(self._plant.coefficients)
        k = self.plant.thrust_constant_ratio
        for i in (7, 8, 9, 10):  # 1/m, 1/J_theta, 1/J_psi, 1/J_phi
            coef[i] = coef[i] * k
        tau = self.plant.thrust_lag_s
        decay = math.exp(-self.dt_s / tau) if tau > 0.0 else 0.0
        mean = tau / self.dt_s * (1.0 - decay) if tau > 0.0 else 0.0
        cq = self.plant.drag_quadratic_kgpm / params.mass_kg
        self._constants = np.array(tuple(coef) + self.controller.constants
                                   + self.controller.differentiator.constants + (self.dt_s,)
                                   + (1.0 if tau > 0.0 else 0.0, decay, mean, 1.0 if cq > 0.0 else 0.0, cq))
        assert self._constants.shape == (N_CONSTANTS,)
        d = self.controller.differentiator
        self._s = np.zeros(STATE_SIZE)
        self._s[:12] = x0
        self._s[_Z:_TARGET] = d.z1 + d.z2 + d.z3
        self._s[_TARGET:_FF] = self.controller.target
        # The rotors start producing the vehicle's hover thrust (it spawns hovering, held).
        self._s[_LAG] = params.weight_n / k
        # The read-only view ``state_vector`` hands out, made once: setting the flag costs more than
        # the view, and it is read several times per outer step (the kernel writes _s in place).
        self._x_view = self._s[:12]
        self._x_view.flags.writeable = False
        self.thrust_n = 0.0
        self.steps = 0

    @property
    def state(self) -> VehicleState:
        """The plant's state now (its fields views of a fresh copy: ``VehicleState.of_vector``)."""
        return VehicleState.of_vector(self._s[:12].copy())

    @property
    def x(self) -> list[float]:
        """The raw 12-vector [p, v, att, att_rate] (a copy)."""
        return self._s[:12].tolist()

    @property
    def state_vector(self) -> np.ndarray:
        """The raw 12-vector [p, v, att, att_rate] as a read-only view: valid until the next
        ``advance`` or ``reset`` (the simulator's hot path; ``x`` is the copy)."""
        return self._x_view

    @property
    def differentiator_state(self) -> tuple[list[float], list[float], list[float]]:
        """The differentiator's (z1, z2, z3), each (theta, psi, phi): the desired attitude and
        its rate and acceleration estimates (a copy)."""
        z = self._s[_Z:_TARGET].tolist()
        return z[0:3], z[3:6], z[6:9]

    @property
    def produced_thrust_n(self) -> float:
        """The thrust the rotors produce now, N: the held command through the lag (if any) and
        the thrust-constant ratio."""
        held = self._s[_LAG] if self.plant.thrust_lag_s > 0.0 else self.thrust_n
        return float(held * self.plant.thrust_constant_ratio)

    @property
    def wind_enu_mps(self) -> tuple[float, float, float]:
        """The wind now (ENU, m/s): the sample the next step flies in (still air: zeros)."""
        if self.wind is None:
            return 0.0, 0.0, 0.0
        return self.wind.velocity_enu(self.steps // self.wind_steps)

    def reset(self, state: VehicleState) -> None:
        self._s[:12] = state.as_array()
        self.controller.set_target(self._s[6:9].tolist())

    def set_attitude_target(self, att_rad, thrust_n: float, rate_ff_radps=None,
                            keep_branch: bool = False) -> np.ndarray:
        """Hold a new setpoint: an Euler triple of the desired rotation and a thrust in N.

        By default the triple may be either of the rotation's two (as decoded from a
        quaternion) and is moved to the one nearest the previous target. keep_branch: the
        triple is the outer loop's own (34) output, kept as it is up to 2 pi per angle; the
        ideal profile's pitch goes past 90 degrees, where the two branches meet and a
        quaternion cannot say which one the outer loop meant. Either way the target the
        differentiator sees is continuous. Returns the triple used.
        """
        prev = self.controller.target
        if keep_branch:
            a0, a1, a2 = (att_rad.tolist() if type(att_rad) is np.ndarray else att_rad)
            p0, p1, p2 = prev
            att = [p0 + wrap_pi(a0 - p0), p1 + wrap_pi(a1 - p1), p2 + wrap_pi(a2 - p2)]
        else:
            att = list(nearest_euler_xyz(att_rad, prev))
        self.controller.set_target(att, rate_ff_radps)
        self.thrust_n = float(thrust_n)
        return np.array(att)

    def _hold(self) -> None:
        """Copy the held setpoint (controller.target, controller.rate_ff, thrust_n) into the
        kernel's state vector."""
        ctl = self.controller
        (t0, t1, t2), ff = ctl.target, ctl.rate_ff
        if ff is None:
            self._s[_TARGET:_WIND] = (t0, t1, t2, 0.0, 0.0, 0.0, self.thrust_n, 0.0)
        else:
            self._s[_TARGET:_WIND] = (t0, t1, t2, ff[0], ff[1], ff[2], self.thrust_n, 1.0)

    def advance(self, n_steps: int) -> None:
        """n fixed steps: attitude law, then RK4 of the plant with thrust and moments held (and
        the wind, sample by sample)."""
        if n_steps <= 0:
            return
        self._hold()
        if self.wind is None:
            advance_kernel(self._constants, self._s, n_steps)
            self.steps += n_steps
            return
        left = n_steps
        while left > 0:
            j, phase = divmod(self.steps, self.wind_steps)
            n = min(left, self.wind_steps - phase)
            self._s[_WIND:_LAG] = self.wind.velocity_enu(j)
            advance_kernel(self._constants, self._s, n)
            self.steps += n
            left -= n


@kernel
def advance_kernel(c, s, n_steps):
    """``InnerLoop.advance`` compiled: n_steps inner steps on the state vector s, in place.

    c: the N_CONSTANTS constants (plant coefficients, law gains, differentiator constants, h,
    the lag's and the quadratic drag's, in the order of ``InnerLoop._constants``); s: the
    STATE_SIZE vector [x (12), z1, z2, z3 (3 each), target (3), rate feed-forward (3), thrust
    (N), feed-forward flag (1.0 or 0.0), wind (3, m/s ENU), lagged thrust and moments (4)].
    Scalar code; with no lag, no quadratic drag and no wind exactly the operations of
    ``FiniteTimeDifferentiator.update``, ``AttitudeController.moments`` and
    ``Rk4Integrator.step`` composed, in the same order; math.pow, fmod and sin/cos are the C
    library's, as in CPython, so it is bit for bit the interpreted composition
    (tests/test_inner_loop_speedup.py).
    """
    h = c[30]
    (kx, ky, kz, g, pth, pps, pph, inv_m, inv_jth, inv_jps, inv_jph,
     k3, k4, a3, a4, cth, cps, cph, jth, jps, jph,
     R, R2, nR3, d1, d2, d3, b1, b2, b3) = (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9],
                                            c[10], c[11], c[12], c[13], c[14], c[15], c[16], c[17], c[18],
                                            c[19], c[20], c[21], c[22], c[23], c[24], c[25], c[26], c[27],
                                            c[28], c[29])
    px, py, pz, vx, vy, vz, th, ps, ph, wth, wps, wph = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7],
                                                         s[8], s[9], s[10], s[11])
    z1t, z1p, z1f, z2t, z2p, z2f, z3t, z3p, z3f = s[12], s[13], s[14], s[15], s[16], s[17], s[18], s[19], s[20]
    tt, tp, tf = s[21], s[22], s[23]  # (theta_d, psi_d, phi_d), held
    ft, fp, ff_ = s[24], s[25], s[26]
    t_cmd = s[27]  # T of (4), held
    a_t = t_cmd * inv_m
    use_ff = s[28] != 0.0
    wx, wy, wz = s[29], s[30], s[31]  # the wind, held
    lag_t, lag_th, lag_ps, lag_ph = s[32], s[33], s[34], s[35]
    use_lag = c[31] != 0.0
    lag_decay, lag_mean = c[32], c[33]
    use_quad = c[34] != 0.0
    cq = c[35]
    cs, sin, cos = math.copysign, math.sin, math.cos
    pi = math.pi
    tau = 2.0 * math.pi
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(n_steps):
        # --- Differentiator (Remark 5), one Euler step; the law below uses z2, z3 from
        # before it. sig^b(x) = |x|^b sign(x), spelled out as in FiniteTimeDifferentiator.
        e = z1t - tt
        s2 = z2t / R
        s3 = z3t / R2
        dz3t = nR3 * (d1 * (e ** b1 if e > 0.0 else -((-e) ** b1) if e < 0.0 else cs(abs(e) ** b1, e))
                      + d2 * (s2 ** b2 if s2 > 0.0 else -((-s2) ** b2) if s2 < 0.0 else cs(abs(s2) ** b2, s2))
                      + d3 * (s3 ** b3 if s3 > 0.0 else -((-s3) ** b3) if s3 < 0.0 else cs(abs(s3) ** b3, s3)))
        e = z1p - tp
        s2 = z2p / R
        s3 = z3p / R2
        dz3p = nR3 * (d1 * (e ** b1 if e > 0.0 else -((-e) ** b1) if e < 0.0 else cs(abs(e) ** b1, e))
                      + d2 * (s2 ** b2 if s2 > 0.0 else -((-s2) ** b2) if s2 < 0.0 else cs(abs(s2) ** b2, s2))
                      + d3 * (s3 ** b3 if s3 > 0.0 else -((-s3) ** b3) if s3 < 0.0 else cs(abs(s3) ** b3, s3)))
        e = z1f - tf
        s2 = z2f / R
        s3 = z3f / R2
        dz3f = nR3 * (d1 * (e ** b1 if e > 0.0 else -((-e) ** b1) if e < 0.0 else cs(abs(e) ** b1, e))
                      + d2 * (s2 ** b2 if s2 > 0.0 else -((-s2) ** b2) if s2 < 0.0 else cs(abs(s2) ** b2, s2))
                      + d3 * (s3 ** b3 if s3 > 0.0 else -((-s3) ** b3) if s3 < 0.0 else cs(abs(s3) ** b3, s3)))

        # --- Attitude law (36)-(38): error (39) wrapped, rate error against the
        # differentiator's rate (or the feed-forward), M = J tau (35).
        e = (tt - th + pi) % tau - pi
        de = (ft if use_ff else z2t) - wth
        m_th = jth * (k3 * (e ** a3 if e > 0.0 else -((-e) ** a3) if e < 0.0 else cs(abs(e) ** a3, e))
                      + k4 * (de ** a4 if de > 0.0 else -((-de) ** a4) if de < 0.0 else cs(abs(de) ** a4, de))
                      + z3t + cth * wth)
        e = (tp - ps + pi) % tau - pi
        de = (fp if use_ff else z2p) - wps
        m_ps = jps * (k3 * (e ** a3 if e > 0.0 else -((-e) ** a3) if e < 0.0 else cs(abs(e) ** a3, e))
                      + k4 * (de ** a4 if de > 0.0 else -((-de) ** a4) if de < 0.0 else cs(abs(de) ** a4, de))
                      + z3p + cps * wps)
        e = (tf - ph + pi) % tau - pi
        de = (ff_ if use_ff else z2f) - wph
        m_ph = jph * (k3 * (e ** a3 if e > 0.0 else -((-e) ** a3) if e < 0.0 else cs(abs(e) ** a3, e))
                      + k4 * (de ** a4 if de > 0.0 else -((-de) ** a4) if de < 0.0 else cs(abs(de) ** a4, de))
                      + z3f + cph * wph)

        # Differentiator state update: z1' = z2, z2' = z3, z3' = dz3.
        z1t += h * z2t
        z1p += h * z2p
        z1f += h * z2f
        z2t += h * z3t
        z2p += h * z3p
        z2f += h * z3f
        z3t += h * dz3t
        z3p += h * dz3p
        z3f += h * dz3f

        # --- Rotor lag (optional): thrust and moments follow the commands through a first-order
        # lag, integrated exactly over the step; the plant gets their mean over it.
        if use_lag:
            a_t = (t_cmd + (lag_t - t_cmd) * lag_mean) * inv_m
            lag_t = t_cmd + (lag_t - t_cmd) * lag_decay
            b_th = (m_th + (lag_th - m_th) * lag_mean) * inv_jth
            lag_th = m_th + (lag_th - m_th) * lag_decay
            b_ps = (m_ps + (lag_ps - m_ps) * lag_mean) * inv_jps
            lag_ps = m_ps + (lag_ps - m_ps) * lag_decay
            b_ph = (m_ph + (lag_ph - m_ph) * lag_mean) * inv_jph
            lag_ph = m_ph + (lag_ph - m_ph) * lag_decay
        else:
            b_th = m_th * inv_jth
            b_ps = m_ps * inv_jps
            b_ph = m_ph * inv_jph
        # --- RK4 of (4)-(5) with T and M held, as Rk4Integrator.step.
        # Stage 1. (4): thrust along the third row of (1), gravity, linear drag.
        st = sin(th)
        ct = cos(th)
        sp = sin(ps)
        cp = cos(ps)
        sf = sin(ph)
        cf = cos(ph)
        cfst = cf * st
        vax = vx - wx  # the air-relative velocity v - w of the drag
        vay = vy - wy
        vaz = vz - wz
        ax1 = a_t * (cfst * cp + sf * sp) - kx * vax
        ay1 = a_t * (cfst * sp - sf * cp) - ky * vay
        az1 = a_t * cf * ct - g - kz * vaz
        if use_quad:
            q = cq * math.sqrt(vax * vax + vay * vay + vaz * vaz)
            ax1 -= q * vax
            ay1 -= q * vay
            az1 -= q * vaz
        dth1 = b_th - pth * wth  # (5)
        dps1 = b_ps - pps * wps
        dph1 = b_ph - pph * wph
        # Stage 2
        vx2 = vx + hh * ax1
        vy2 = vy + hh * ay1
        vz2 = vz + hh * az1
        wth2 = wth + hh * dth1
        wps2 = wps + hh * dps1
        wph2 = wph + hh * dph1
        t = th + hh * wth
        u = ps + hh * wps
        f = ph + hh * wph
        st = sin(t)
        ct = cos(t)
        sp = sin(u)
        cp = cos(u)
        sf = sin(f)
        cf = cos(f)
        cfst = cf * st
        vax = vx2 - wx  # the air-relative velocity v - w of the drag
        vay = vy2 - wy
        vaz = vz2 - wz
        ax2 = a_t * (cfst * cp + sf * sp) - kx * vax
        ay2 = a_t * (cfst * sp - sf * cp) - ky * vay
        az2 = a_t * cf * ct - g - kz * vaz
        if use_quad:
            q = cq * math.sqrt(vax * vax + vay * vay + vaz * vaz)
            ax2 -= q * vax
            ay2 -= q * vay
            az2 -= q * vaz
        dth2 = b_th - pth * wth2
        dps2 = b_ps - pps * wps2
        dph2 = b_ph - pph * wph2
        # Stage 3
        vx3 = vx + hh * ax2
        vy3 = vy + hh * ay2
        vz3 = vz + hh * az2
        wth3 = wth + hh * dth2
        wps3 = wps + hh * dps2
        wph3 = wph + hh * dph2
        t = th + hh * wth2
        u = ps + hh * wps2
        f = ph + hh * wph2
        st = sin(t)
        ct = cos(t)
        sp = sin(u)
        cp = cos(u)
        sf = sin(f)
        cf = cos(f)
        cfst = cf * st
        vax = vx3 - wx  # the air-relative velocity v - w of the drag
        vay = vy3 - wy
        vaz = vz3 - wz
        ax3 = a_t * (cfst * cp + sf * sp) - kx * vax
        ay3 = a_t * (cfst * sp - sf * cp) - ky * vay
        az3 = a_t * cf * ct - g - kz * vaz
        if use_quad:
            q = cq * math.sqrt(vax * vax + vay * vay + vaz * vaz)
            ax3 -= q * vax
            ay3 -= q * vay
            az3 -= q * vaz
        dth3 = b_th - pth * wth3
        dps3 = b_ps - pps * wps3
        dph3 = b_ph - pph * wph3
        # Stage 4
        vx4 = vx + h * ax3
        vy4 = vy + h * ay3
        vz4 = vz + h * az3
        wth4 = wth + h * dth3
        wps4 = wps + h * dps3
        wph4 = wph + h * dph3
        t = th + h * wth3
        u = ps + h * wps3
        f = ph + h * wph3
        st = sin(t)
        ct = cos(t)
        sp = sin(u)
        cp = cos(u)
        sf = sin(f)
        cf = cos(f)
        cfst = cf * st
        vax = vx4 - wx  # the air-relative velocity v - w of the drag
        vay = vy4 - wy
        vaz = vz4 - wz
        ax4 = a_t * (cfst * cp + sf * sp) - kx * vax
        ay4 = a_t * (cfst * sp - sf * cp) - ky * vay
        az4 = a_t * cf * ct - g - kz * vaz
        if use_quad:
            q = cq * math.sqrt(vax * vax + vay * vay + vaz * vaz)
            ax4 -= q * vax
            ay4 -= q * vay
            az4 -= q * vaz
        dth4 = b_th - pth * wth4
        dps4 = b_ps - pps * wps4
        dph4 = b_ph - pph * wph4
        # Combination (position first: it uses the old v).
        px += h6 * (vx + 2.0 * (vx2 + vx3) + vx4)
        py += h6 * (vy + 2.0 * (vy2 + vy3) + vy4)
        pz += h6 * (vz + 2.0 * (vz2 + vz3) + vz4)
        th += h6 * (wth + 2.0 * (wth2 + wth3) + wth4)
        ps += h6 * (wps + 2.0 * (wps2 + wps3) + wps4)
        ph += h6 * (wph + 2.0 * (wph2 + wph3) + wph4)
        vx += h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4)
        vy += h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4)
        vz += h6 * (az1 + 2.0 * (az2 + az3) + az4)
        wth += h6 * (dth1 + 2.0 * (dth2 + dth3) + dth4)
        wps += h6 * (dps1 + 2.0 * (dps2 + dps3) + dps4)
        wph += h6 * (dph1 + 2.0 * (dph2 + dph3) + dph4)
    s[0], s[1], s[2], s[3], s[4], s[5] = px, py, pz, vx, vy, vz
    s[6], s[7], s[8], s[9], s[10], s[11] = th, ps, ph, wth, wps, wph
    s[12], s[13], s[14], s[15], s[16], s[17] = z1t, z1p, z1f, z2t, z2p, z2f
    s[18], s[19], s[20] = z3t, z3p, z3f
    s[32], s[33], s[34], s[35] = lag_t, lag_th, lag_ps, lag_ph
