"""The compiled whole-run loop (sim/engine.py packs a scenario into its arrays): ``run_steps``
steps every agent and every vehicle of a run over a span of outer steps, with the semantics of
sim/reference.py ``ReferenceSimulator.run`` (docs/design/two-loops.md), calling the very kernels
the general loop calls: the follower's ``outer_step_kernel`` (agents/follower_kernel.py), the
inner loop's ``advance_kernel`` (sim/inner_kernel.py) and the laws of the flown leader
(agents/leader.py ``LeaderVehicleCore.step``). What the general loop does in Python around them
(messages, the leader's trajectory, the setpoint's branch, the network's deliveries and the
neighbour trust of agents/trust.py) is written out here on arrays, operation for operation.

Layout (the one place that knows it, with sim/engine_pack.py): agent a = 0 is the leader, a = i + 1
follower i (the scenario's order); a message is a row (t_s, then EstimateMessage.flat); the ring
holds the rows (and plans) of the last steps, step s in slot (s + 1) % L.
"""
from __future__ import annotations

import math

import numpy as np

from agents.finite_time import sig_scalar
from agents.follower_kernel import (
    CHANNELS, NB_A, NB_LAW, O_ATT_D, O_MSG, O_SATURATED, O_THRUST, OUT_SIZE,
    commanded_acceleration_xyz, outer_step_kernel,
)
from agents.jit import kernel
from agents.messages import FLAT_SIZE, M_A, M_P, M_P_EST, M_P_EST_RATE, M_V, M_V_EST, ROW_SIZE
from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz
from sim.inner_kernel import S_FF, S_TARGET, S_THRUST, S_USE_FF, S_WIND, advance_kernel, wrap_pi_scalar

# --- The leader's constants lc, by name ------------------------------------------------------
L_RADIUS, L_RATE, L_CLIMB, L_PHASE, L_CENTER = 0, 1, 2, 3, 4  # the Helix (centre: 3)
L_K1, L_K2, L_A1, L_A2 = 7, 8, 9, 10  # the flown leader's law (PositionGains)
L_DRAG = 11  # its nominal drag k/m (3)
L_G, L_MASS, L_YAW_D = 14, 15, 16
L_A_MAX, L_AZ_MIN, L_TAN_TILT, L_LIMITED = 17, 18, 19, 20  # limit_constants of its profile
L_SIZE = 21
# --- The run's scalars cfg, by name ----------------------------------------------------------
G_DT, G_N_INNER, G_VIRTUAL, G_EMULATED, G_PIPELINED = 0, 1, 2, 3, 4
G_TIMEOUT, G_MARGIN, G_HAS_MARGIN, G_DEGREE_CAP, G_MAX_LAG = 5, 6, 7, 8, 9
G_SIZE = 10
# --- A trust change (one row of ``changes``) --------------------------------------------------
T_STEP, T_FOLLOWER, T_NEIGHBOUR, T_TRUSTED, T_REASON, T_VALUE = 0, 1, 2, 3, 4, 5
T_SIZE = 6
# Reasons (agents/trust.py NeighbourTrust.inbox), their value: the age [s] or the error [m].
R_NO_MESSAGE, R_STALE, R_OFF_SLOT, R_READMITTED = 0, 1, 2, 3
TRUST_EPS_S = 1e-9  # NeighbourTrust.inbox's slack on the timeout
NO_STEP = -2  # no message delivered yet (steps start at -1, the initial publication)
OK = -1  # run_steps' return when every step ran


@kernel
def helix_state(lc, t_s):
    """Helix.state_xyz on the constants: (p, v, a) as nine floats."""
    r, w = lc[L_RADIUS], lc[L_RATE]
    a = w * t_s + lc[L_PHASE]
    s, c = math.sin(a), math.cos(a)
    return (lc[L_CENTER] + r * s, lc[L_CENTER + 1] + r * c, lc[L_CENTER + 2] + lc[L_CLIMB] * t_s,
            r * w * c, -r * w * s, lc[L_CLIMB], -r * w * w * s, -r * w * w * c, 0.0)


@kernel
def leader_row(lc, t_s, row):
    """The virtual leader's message (leader_message_xyz) into row: (t, p, v, v, a, p, v, a)."""
    px, py, pz, vx, vy, vz, ax, ay, az = helix_state(lc, t_s)
    row[0] = t_s
    vals = (px, py, pz, vx, vy, vz, vx, vy, vz, ax, ay, az, px, py, pz, vx, vy, vz, ax, ay, az)
    for q in range(FLAT_SIZE):
        row[1 + q] = vals[q]


@kernel
def flown_leader_step(lc, t_s, p, v, frame_yaw, row, att):
    """LeaderVehicleCore.step compiled: the message into row, (theta_d, psi_d, phi_d) into att;
    returns the thrust [N]. The law tracks the trajectory, u = k1 sig(p_ref - p) + k2 sig(v_ref -
    v) + a_ref + (k/m) v + g e_z, then the limits and (34)."""
    ref = helix_state(lc, t_s)
    k1, k2, a1, a2, g = lc[L_K1], lc[L_K2], lc[L_A1], lc[L_A2], lc[L_G]
    u = np.empty(3)
    for c in range(3):
        u[c] = (k1 * sig_scalar(ref[c] - p[c], a1) + k2 * sig_scalar(ref[3 + c] - v[c], a2) + ref[6 + c]
                + lc[L_DRAG + c] * v[c])
    ux, uy, uz, _ = limit_command_xyz(u[0], u[1], u[2] + g, lc[L_A_MAX], lc[L_AZ_MIN], lc[L_TAN_TILT],
                                      lc[L_LIMITED] != 0.0)
    thrust, th, ps, ph = desired_thrust_attitude_xyz(ux, uy, uz, lc[L_YAW_D], lc[L_MASS], frame_yaw)
    acc = commanded_acceleration_xyz(ux, uy, uz, v[0], v[1], v[2], lc[L_DRAG], lc[L_DRAG + 1], lc[L_DRAG + 2], g)
    row[0] = t_s
    vals = (p[0], p[1], p[2], v[0], v[1], v[2], v[0], v[1], v[2], acc[0], acc[1], acc[2],
            p[0], p[1], p[2], v[0], v[1], v[2], acc[0], acc[1], acc[2])
    for q in range(FLAT_SIZE):
        row[1 + q] = vals[q]
    att[0], att[1], att[2] = th, ps, ph
    return thrust


@kernel
def hold_setpoint(s, att, thrust_n, used):
    """InnerLoop.set_attitude_target(att, thrust, keep_branch=True) and its hold: each angle moved
    to within pi of the held one (the outer loop's own branch), no feed-forward; the triple used
    into ``used``."""
    for a in range(3):
        prev = s[S_TARGET + a]
        d = att[a] - prev
        used[a] = prev + wrap_pi_scalar(d)
        s[S_TARGET + a] = used[a]
        s[S_FF + a] = 0.0
    s[S_THRUST] = thrust_n
    s[S_USE_FF] = 0.0


@kernel
def finite_message(row, plan):
    """What EstimateMessage checks of a message: its values' sum, its plan's and t_s finite."""
    total = 0.0
    for q in range(1, ROW_SIZE):
        total += row[q]
    extra = 0.0
    for q in range(plan.shape[0]):
        extra += plan[q]
    return math.isfinite(total) and math.isfinite(extra) and math.isfinite(row[0])


@kernel
def numpy_sum(w):
    """numpy's pairwise sum of a float vector (as ``w.sum()`` adds, for fewer than 128 values: eight
    partial sums), so the gain rule's weights are those of PositionGains.law_weights, bit for bit."""
    n = w.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += w[i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = w[j]
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += w[i + j]
        i += 8
    res = (r[0] + r[1] + (r[2] + r[3])) + (r[4] + r[5] + (r[6] + r[7]))
    while i < n:
        res += w[i]
        i += 1
    return res


@kernel
def law_weights_into(nbc, li, cap):
    """PositionGains.law_weights of nbc[:, NB_A] into nbc[:, NB_LAW] (the gain rule): w_i0 = a_i0,
    w_ij = c_i a_ij with c_i = min(1, (D - a_i0) / sum_j a_ij)."""
    n = nbc.shape[0]
    w = np.ascontiguousarray(nbc[:, NB_A])
    b = w[li] if li >= 0 else 0.0
    f = numpy_sum(w) - b
    if not f > 0.0 or f + b <= cap:
        for j in range(n):
            nbc[j, NB_LAW] = w[j]
        return
    c = (cap - b) / f
    for j in range(n):
        nbc[j, NB_LAW] = w[j] * c
    if li >= 0:
        nbc[li, NB_LAW] = w[li]


@kernel
def take_plan(plan_flat, late, m_steps, dest):
    """FollowerCore.outer_step's plan of a neighbour: (CHANNELS, M, 3) from the flat plan, shifted
    ``late`` steps to line up, its last entry held."""
    for ch in range(CHANNELS):
        for m in range(m_steps):
            src = min(m + late, m_steps - 1)
            for a in range(3):
                dest[ch, m, a] = plan_flat[(ch * m_steps + src) * 3 + a]


@kernel
def formation_error(row, offset, t_s):
    """agents/trust.py formation_error_m of a message row brought to t_s: |xhat - x + d_i0|."""
    dt = t_s - row[0]
    h = 0.5 * dt * dt
    nb = row[1:]
    total = 0.0
    for a in range(3):
        pe = nb[M_P_EST + a] + dt * nb[M_P_EST_RATE + a]
        p = nb[M_P + a] + dt * nb[M_V + a] + h * nb[M_A + a]
        total += (pe - p + offset[a]) ** 2.0
    return math.sqrt(total)


@kernel
def measure(x, sens, has_sens, a, k, m9):
    """What agent a's autopilot reports at step k (ReferenceSimulator.measured): the true state's
    first nine values, or those plus its sensor errors of sample k, into m9."""
    if has_sens[a]:
        for q in range(9):
            m9[q] = x[q] + sens[a, k, q]
    else:
        for q in range(9):
            m9[q] = x[q]


@kernel
def plan_lateness(t_s, msg_t_s, dt_s, m_steps):
    """How many steps a neighbour's plan is behind (FollowerCore.outer_step): round(age / dt) - 1,
    within [0, M - 1]."""
    return min(max(int(np.rint((t_s - msg_t_s) / dt_s)) - 1, 0), m_steps - 1)


@kernel
def log_change(changes, n_changes, k, i, label, trusted, reason, value):
    r = n_changes[0]
    changes[r, T_STEP], changes[r, T_FOLLOWER], changes[r, T_NEIGHBOUR] = k, i, label
    changes[r, T_TRUSTED], changes[r, T_REASON], changes[r, T_VALUE] = 1.0 if trusted else 0.0, reason, value
    n_changes[0] = r + 1


@kernel
def network_inbox(k, i, cfg, ring, ring_plan, labels, offsets, nb_agent, deg, arrival, newest_step, newest_row,
                  newest_plan, trusted, seen, inbox, changes, n_changes):
    """Follower i's inbox at step k with the network emulated (sim/network.py StepInbox, then
    agents/trust.py NeighbourTrust.inbox): each neighbour's newest delivered message, and whether
    it is trusted now (into inbox[q]); the trust's drops and re-admissions logged."""
    t = k * cfg[G_DT]
    big = ring.shape[0]
    lag = int(cfg[G_MAX_LAG])
    own_err = formation_error(ring[k % big, i + 1], offsets[i + 1], t)
    for q in range(deg[i]):
        j = nb_agent[i, q]
        best = newest_step[i, q]
        for s in range(max(k - 1 - lag, -1), k):
            if arrival[i, q, s + 1] <= k and s > best:
                best = s
        if best != newest_step[i, q]:
            newest_step[i, q] = best
            newest_row[i, q, :] = ring[(best + 1) % big, j]
            newest_plan[i, q, :] = ring_plan[(best + 1) % big, j]
        ok, reason, value = True, R_READMITTED, 0.0
        if best == NO_STEP:
            ok, reason = False, R_NO_MESSAGE
        else:
            age = t - newest_row[i, q, 0]
            if age > cfg[G_TIMEOUT] + TRUST_EPS_S:
                ok, reason, value = False, R_STALE, age
            elif seen[i, q] and not trusted[i, q] and cfg[G_HAS_MARGIN] != 0.0 and j != 0:
                err = formation_error(newest_row[i, q], offsets[j], t)
                if err > own_err + cfg[G_MARGIN]:
                    ok, reason, value = False, R_OFF_SLOT, err
        if ok:
            if not trusted[i, q]:
                trusted[i, q] = True
                if seen[i, q]:
                    log_change(changes, n_changes, k, i, labels[j], True, R_READMITTED, 0.0)
                seen[i, q] = True
        elif trusted[i, q]:
            trusted[i, q] = False
            log_change(changes, n_changes, k, i, labels[j], False, reason, value)
        inbox[q] = ok


@kernel
def run_steps(k0, k1, cfg, lc, labels, offsets, fc, nbc, nbw, nb_agent, deg, lidx, fstate, rows, plans, memory,
              pipe, core_in, ic, istate, wind, has_wind, sens, has_sens, ring, ring_plan, arrival, newest_step,
              newest_row, newest_plan, trusted, seen, changes, n_changes, rec_pva, rec_att_d, rec_thrust, rec_sat,
              rec_est, rec_leader, rec_meas):
    """Outer steps k0 .. k1 - 1 of the run (ReferenceSimulator.run's loop body), recording into
    the rec_ arrays. Returns OK, or the step at which a message was not finite (where
    EstimateMessage raises: sim/engine.py then runs the general loop for its error).

    The records are planes of what RunRecord holds, each (K, N, 3) contiguous, so that the record
    takes them as they are: rec_pva (3, K, N, 3) the followers' p, v, att; rec_est (2, K, N, 3)
    their estimates xhat, vhat; rec_leader (2, K, 3) the leader's p, v; rec_meas (3, K or 0, N,
    3) what the followers' autopilots measured (sensor noise only)."""
    dt = cfg[G_DT]
    n_inner = int(cfg[G_N_INNER])
    virtual = cfg[G_VIRTUAL] != 0.0
    emulated = cfg[G_EMULATED] != 0.0
    pipelined = cfg[G_PIPELINED] != 0.0
    n_f = fc.shape[0]
    big = ring.shape[0]
    n_rec = rec_pva.shape[1]
    m_steps = plans.shape[3]
    att = np.empty(3)
    used = np.empty(3)
    m9 = np.empty(9)
    p3 = np.empty(3)  # the position and velocity handed to the follower's step (it keeps neither)
    v3 = np.empty(3)
    inbox = np.empty(nbc.shape[1], dtype=np.bool_)
    for k in range(k0, k1):
        t = k * dt
        cur = (k + 1) % big
        prev = k % big
        if virtual:
            leader_row(lc, t, ring[cur, 0])
        else:
            x = istate[0]
            measure(x, sens, has_sens, 0, k, m9)
            thrust = flown_leader_step(lc, t, m9[0:3].copy(), m9[3:6].copy(), m9[7], ring[cur, 0], att)
            if not finite_message(ring[cur, 0], ring_plan[cur, 0, :0]):
                return k
            hold_setpoint(istate[0], att, thrust, used)
            for a in range(6):
                rec_leader[a // 3, k, a % 3] = x[a]
        for i in range(n_f):
            ai = i + 1
            d = deg[i]
            if emulated:
                network_inbox(k, i, cfg, ring, ring_plan, labels, offsets, nb_agent, deg, arrival, newest_step,
                              newest_row, newest_plan, trusted, seen, inbox, changes, n_changes)
                changed = False
                for q in range(d):
                    if inbox[q] != core_in[i, q]:
                        changed = True
                    core_in[i, q] = inbox[q]
                    if inbox[q]:
                        rows[i, q, :] = newest_row[i, q]
                        if pipelined and nb_agent[i, q] != 0:
                            take_plan(newest_plan[i, q], plan_lateness(t, newest_row[i, q, 0], dt, m_steps), m_steps,
                                      plans[i, q])
                if changed:  # FollowerCore.outer_step: the sums' weights of the neighbours in the inbox
                    for q in range(d):
                        nbc[i, q, NB_A] = nbw[i, q] * (1.0 if inbox[q] else 0.0)
                    law_weights_into(nbc[i, :d], lidx[i], cfg[G_DEGREE_CAP])
            else:
                for q in range(d):
                    j = nb_agent[i, q]
                    for c in range(ROW_SIZE):
                        rows[i, q, c] = ring[prev, j, c]
                    if pipelined and j != 0:
                        take_plan(ring_plan[prev, j], plan_lateness(t, ring[prev, j, 0], dt, m_steps), m_steps,
                                  plans[i, q])
            x = istate[ai]
            measure(x, sens, has_sens, ai, k, m9)
            if has_sens[ai]:
                for q in range(9):
                    rec_meas[q // 3, k, i, q % 3] = m9[q]
            for a in range(3):
                p3[a] = m9[a]
                v3[a] = m9[3 + a]
            out = outer_step_kernel(fc[i], nbc[i, :d], fstate[i], rows[i, :d], t, p3, v3, m9[7], plans[i, :d],
                                    memory[i], pipe[i])
            row = ring[cur, ai]
            row[0] = out[0]
            for q in range(FLAT_SIZE):
                row[1 + q] = out[O_MSG + q]
            plan = ring_plan[cur, ai]
            for q in range(plan.shape[0]):
                plan[q] = out[OUT_SIZE + q]
            if not finite_message(row, plan):
                return k
            for a in range(3):
                att[a] = out[O_ATT_D + a]
            hold_setpoint(istate[ai], att, out[O_THRUST], used)
            for q in range(9):  # p, v, att: the records' planes (one copy each, no rates)
                rec_pva[q // 3, k, i, q % 3] = x[q]
            for a in range(3):
                rec_att_d[k, i, a] = used[a]
                rec_est[0, k, i, a] = out[O_MSG + M_P_EST + a]
                rec_est[1, k, i, a] = out[O_MSG + M_V_EST + a]
            rec_thrust[k, i] = out[O_THRUST]
            rec_sat[k, i] = out[O_SATURATED] != 0.0
        if virtual:
            for a in range(6):
                rec_leader[a // 3, k, a % 3] = ring[cur, 0, 1 + M_P + a]  # its message's p_m, then v_mps
        if k < n_rec - 1:
            for a in range(0 if not virtual else 1, istate.shape[0]):
                if has_wind[a]:
                    for c in range(3):
                        istate[a, S_WIND + c] = wind[a, k, c]
                advance_kernel(ic[a], istate[a], n_inner)
    return OK

