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
