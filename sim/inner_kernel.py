"""The compiled inner step of one vehicle, ``advance_kernel``: the differentiator (Remark 5),
the attitude law (36)-(38) and the RK4 of (4)-(5) fused in one loop over local floats.

sim/inner_loop.py ``InnerLoop`` packs the constants and holds the state vector; the names below
give every position in them. With every disturbance off the kernel does exactly the
floating-point operations, in the same order, of ``FiniteTimeDifferentiator.update``,
``AttitudeController.moments`` and ``Rk4Integrator.step`` composed, so its states are bit for bit
theirs (tests/unit/test_inner_loop_kernel_equivalence.py holds it to that): v - 0.0 is v, and
x * 1.0 is x.
"""
from __future__ import annotations

import math

from agents.jit import kernel

# --- The state vector s, by name ------------------------------------------------------------
S_X = 0  # the plant's 12-vector [p, v, att, att_rate] (X_SIZE)
X_SIZE = 12
S_Z = 12  # the differentiator's z1, z2, z3, each (theta, psi, phi) (9)
S_TARGET = 21  # the held (theta_d, psi_d, phi_d) (3)
S_FF = 24  # the held rate feed-forward (3)
S_THRUST = 27  # the held thrust T of (4) [N]
S_USE_FF = 28  # 1.0: the rate error is against the feed-forward, 0.0: against the differentiator
S_WIND = 29  # the held wind (3, m/s ENU)
S_LAG = 32  # the lagged thrust [N] and moments [N m] (4)
STATE_SIZE = 36
# --- The constants c, by name ---------------------------------------------------------------
# 0-10: Rk4Integrator.coefficients (k/m (3), g, c_theta, c_psi, c_phi, 1/m, 1/J (3)); 11-20:
# AttitudeController.constants; 21-29: FiniteTimeDifferentiator.constants; then these.
C_INV_M, C_INV_J = 7, 8  # 1/m, and 1/J_theta, 1/J_psi, 1/J_phi from C_INV_J (3)
C_H = 30  # the inner step h [s]
C_LAG = 31  # 1.0: the rotor lag is on
C_LAG_DECAY, C_LAG_MEAN = 32, 33  # e^(-h/tau), (tau/h)(1 - e^(-h/tau))
C_QUAD = 34  # 1.0: the quadratic drag is on
C_CQ = 35  # c_q / m [1/m]
N_CONSTANTS = 36
TWO_PI = 2.0 * math.pi  # the period the attitude error (39) is wrapped over


@kernel
def sig_pow(x, b):
    """sig^b(x) = |x|^b sign(x), spelled out as in FiniteTimeDifferentiator (bit for bit the
    copysign form; math.copysign keeps the sign of a zero)."""
    return x ** b if x > 0.0 else -((-x) ** b) if x < 0.0 else math.copysign(abs(x) ** b, x)


@kernel
def wrap_pi_scalar(x):
    """x wrapped to [-pi, pi): the compiled twin of agents/frames.py ``wrap_pi`` (which the general
    loop's setpoint branch uses), bit for bit, with the C library's fmod only where x + pi is
    outside [0, 2 pi) (inside, the remainder is x + pi itself: the attitude error and the
    setpoint's branch are almost always so)."""
    y = x + math.pi
    return (y if 0.0 <= y < TWO_PI else y % TWO_PI) - math.pi


@kernel
def differentiator_jerk(z1, z2, z3, target, R, R2, nR3, d1, d2, d3, b1, b2, b3):
    """z3' of one channel of the differentiator (Remark 5): -R^3 (a1 sig^b1(z1 - r) + a2
    sig^b2(z2 / R) + a3 sig^b3(z3 / R^2)), with nR3 = -R^3 and d = a."""
    return nR3 * (d1 * sig_pow(z1 - target, b1) + d2 * sig_pow(z2 / R, b2) + d3 * sig_pow(z3 / R2, b3))


@kernel
def attitude_moment(target, angle, rate_ref, rate, z3, inertia, k3, k4, a3, a4, damping):
    """One channel of the attitude law (36)-(38), M = J tau (35): the error (39) wrapped to
    [-pi, pi), the rate error against rate_ref (the differentiator's rate or the feed-forward)."""
    e = wrap_pi_scalar(target - angle)
    de = rate_ref - rate
    return inertia * (k3 * sig_pow(e, a3) + k4 * sig_pow(de, a4) + z3 + damping * rate)


@kernel
def plant_derivatives(th, ps, ph, vx, vy, vz, wth, wps, wph, a_t, b_th, b_ps, b_ph, wx, wy, wz, kx, ky, kz, g,
                      pth, pps, pph, use_quad, cq):
    """The right-hand side of (4)-(5) at one RK4 stage, with T / m (a_t) and M / J (b_) held:
    (v', att_rate') as six floats. (4): thrust along the third row of (1), gravity, the drag on
    the air-relative velocity v - w (linear, and quadratic if use_quad); (5): the damped rates."""
    st = math.sin(th)
    ct = math.cos(th)
    sp = math.sin(ps)
    cp = math.cos(ps)
    sf = math.sin(ph)
    cf = math.cos(ph)
    cfst = cf * st
    vax = vx - wx
    vay = vy - wy
    vaz = vz - wz
    ax = a_t * (cfst * cp + sf * sp) - kx * vax
    ay = a_t * (cfst * sp - sf * cp) - ky * vay
    az = a_t * cf * ct - g - kz * vaz
    if use_quad:
        q = cq * math.sqrt(vax * vax + vay * vay + vaz * vaz)
        ax -= q * vax
        ay -= q * vay
        az -= q * vaz
    return ax, ay, az, b_th - pth * wth, b_ps - pps * wps, b_ph - pph * wph


@kernel
def advance_kernel(c, s, n_steps):
    """``InnerLoop.advance`` compiled: n_steps inner steps on the state vector s, in place.

    c: the N_CONSTANTS constants (plant coefficients, law gains, differentiator constants, h,
    the lag's and the quadratic drag's, in the order of ``InnerLoop._constants``); s: the
    STATE_SIZE vector [x (12), z1, z2, z3 (3 each), target (3), rate feed-forward (3), thrust
    (N), feed-forward flag (1.0 or 0.0), wind (3, m/s ENU), lagged thrust and moments (4)]: the
    S_ names above.
    Scalar code; with no lag, no quadratic drag and no wind exactly the operations of
    ``FiniteTimeDifferentiator.update``, ``AttitudeController.moments`` and
    ``Rk4Integrator.step`` composed, in the same order; math.pow, fmod and sin/cos are the C
    library's, as in CPython, so it is bit for bit the interpreted composition
    (tests/unit/test_inner_loop_kernel_equivalence.py).
    """
    h = c[C_H]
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
    t_cmd = s[S_THRUST]  # T of (4), held
    a_t = t_cmd * inv_m
    use_ff = s[S_USE_FF] != 0.0
    wx, wy, wz = s[29], s[30], s[31]  # the wind, held
    lag_t, lag_th, lag_ps, lag_ph = s[32], s[33], s[34], s[35]
    use_lag = c[C_LAG] != 0.0
    lag_decay, lag_mean = c[C_LAG_DECAY], c[C_LAG_MEAN]
    use_quad = c[C_QUAD] != 0.0
    cq = c[C_CQ]
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(n_steps):
        # --- Differentiator (Remark 5), one Euler step; the law below uses z2, z3 from before it.
        dz3t = differentiator_jerk(z1t, z2t, z3t, tt, R, R2, nR3, d1, d2, d3, b1, b2, b3)
        dz3p = differentiator_jerk(z1p, z2p, z3p, tp, R, R2, nR3, d1, d2, d3, b1, b2, b3)
        dz3f = differentiator_jerk(z1f, z2f, z3f, tf, R, R2, nR3, d1, d2, d3, b1, b2, b3)

        # --- Attitude law (36)-(38), per channel.
        m_th = attitude_moment(tt, th, ft if use_ff else z2t, wth, z3t, jth, k3, k4, a3, a4, cth)
        m_ps = attitude_moment(tp, ps, fp if use_ff else z2p, wps, z3p, jps, k3, k4, a3, a4, cps)
        m_ph = attitude_moment(tf, ph, ff_ if use_ff else z2f, wph, z3f, jph, k3, k4, a3, a4, cph)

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
        # --- RK4 of (4)-(5) with T and M held, as Rk4Integrator.step: four stages, each at the
        # state the last one's derivatives reach (half a step, half a step, a whole step).
        held = (a_t, b_th, b_ps, b_ph, wx, wy, wz, kx, ky, kz, g, pth, pps, pph, use_quad, cq)
        ax1, ay1, az1, dth1, dps1, dph1 = plant_derivatives(th, ps, ph, vx, vy, vz, wth, wps, wph, *held)
        vx2, vy2, vz2, wth2, wps2, wph2 = (vx + hh * ax1, vy + hh * ay1, vz + hh * az1,
                                           wth + hh * dth1, wps + hh * dps1, wph + hh * dph1)
        ax2, ay2, az2, dth2, dps2, dph2 = plant_derivatives(th + hh * wth, ps + hh * wps, ph + hh * wph,
                                                            vx2, vy2, vz2, wth2, wps2, wph2, *held)
        vx3, vy3, vz3, wth3, wps3, wph3 = (vx + hh * ax2, vy + hh * ay2, vz + hh * az2,
                                           wth + hh * dth2, wps + hh * dps2, wph + hh * dph2)
        ax3, ay3, az3, dth3, dps3, dph3 = plant_derivatives(th + hh * wth2, ps + hh * wps2, ph + hh * wph2,
                                                            vx3, vy3, vz3, wth3, wps3, wph3, *held)
        vx4, vy4, vz4, wth4, wps4, wph4 = (vx + h * ax3, vy + h * ay3, vz + h * az3,
                                           wth + h * dth3, wps + h * dps3, wph + h * dph3)
        ax4, ay4, az4, dth4, dps4, dph4 = plant_derivatives(th + h * wth3, ps + h * wps3, ph + h * wph3,
                                                            vx4, vy4, vz4, wth4, wps4, wph4, *held)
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
