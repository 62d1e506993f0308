"""The compiled outer step of the paper's follower: observer (10)-(12), position law (19)-(21),
limits, (34) in one function, ``outer_step_kernel``, composed of the compiled laws
(agents/observer.py, position.py, thrust_attitude.py).

Its arguments are float arrays; the names below give every position in them (the one place
that knows them). agents/follower.py ``FollowerCore`` packs the constants and the state and
turns messages into rows and back. Nothing global, no I/O.
"""
from __future__ import annotations

import numpy as np

from agents.jit import kernel
from agents.messages import FLAT_SIZE, M_A, M_P, M_P_EST, M_P_EST_RATE, M_V, M_V_EST, M_V_EST_RATE
from agents.observer import N_CONSENSUS_SUMS, SUMS_TOTAL, consensus_sums_xyz, pipelined_rates, rate_from_sums_xyz
from agents.position import position_command_xyz
from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz


@kernel
def commanded_acceleration_xyz(ux, uy, uz, vx, vy, vz, kx, ky, kz, gravity_mps2):
    """The acceleration (17) gives for the (limited) command u, on floats: u - (k/m) v - g e_z, as
    (a_x, a_y, a_z)."""
    return ux - kx * vx, uy - ky * vy, uz - kz * vz - gravity_mps2



# --- outer_step_kernel's vectors, by name ---------------------------------------------------
# Constants c, packed by FollowerCore (``_constants``); Kx: first index, 3 values where noted.
C_DT = 0  # outer step [s]; 0: the continuous observer
C_G = 1  # nominal gravity [m/s^2]
C_MASS = 2  # nominal mass [kg]
C_YAW_D = 3  # psi_d [rad]
C_ETA = 4  # observer eta, x y z (3)
C_ALPHA = 7  # observer alpha, x y z (3)
C_K1, C_K2, C_A1, C_A2 = 10, 11, 12, 13  # (19)-(21): k1, k2, alpha1, alpha2
C_DRAG = 14  # nominal drag k/m [1/s], x y z (3)
C_A_MAX, C_AZ_MIN, C_TAN_TILT, C_LIMITED = 17, 18, 19, 20  # the profile's limit_constants
C_PREDICT = 21  # 1.0: bring neighbours' messages to t (EstimateMessage.predicted)
C_PIPELINED = 22  # 1.0: the pipelined exchange
C_LEADER = 23  # the leader's index among the neighbours, -1.0 if it is not one
C_SIZE = 24  # then, pipelined, ObserverExchange.weights()
# State, updated in place: the estimates, their rates of the last step, the last step's time.
S_P_EST, S_V_EST, S_P_RATE, S_V_RATE = 0, 3, 6, 9  # 3 each
S_T = 12  # t of the last step [s]
S_STARTED = 13  # 1.0 once there was a step (or an initial message)
S_P_SUMS, S_V_SUMS = 14, 21  # the last step's sums of (10)-(12), consensus_sums_xyz (N_CONSENSUS_SUMS each)
S_HOLD_P = 28  # where the vehicle holds while it trusts no neighbour [m] (3)
S_HOLDING = 31  # 1.0 while it trusts no neighbour
STATE_SIZE = 32
# Per neighbour, nbc: a_ij of the observer, d_ij = d_i0 - d_j0 (3), w_ij of the position law.
NB_A, NB_OFFSET, NB_LAW = 0, 1, 4
NB_SIZE = 5
# Output: out[O_T:O_MSG + FLAT_SIZE] is the message's row (t_s, then its flat values).
O_T = 0  # t_s
O_MSG = 1  # the message's vectors in the order of FIELDS_3 (FLAT_SIZE)
O_U = 22  # u before limits (3)
O_THRUST = 25  # T_d [N]
O_ATT_D = 26  # theta_d, psi_d, phi_d (3)
O_SATURATED = 29  # 1.0 if the limits changed u
OUT_SIZE = 30  # then, pipelined, the plan to publish (M steps x (position, velocity) x 3)
# Jacobi exchange: against neighbour information at least two steps old, the decay of (14) is
# made exact over this many times its age instead of over one step (the choice of 8:
# docs/results/numerics.md).
DELAYED_DECAY_SPREAD = 8.0
# Information counts as two steps old from 2 dt (1 - STALE_AGE_REL_TOL) on: the ages are
# differences of step times, 2 dt up to rounding.
STALE_AGE_REL_TOL = 1e-6
# A step is on time when tau = dt within ON_TIME_REL_TOL * dt (``_advance_estimates``).
ON_TIME_REL_TOL = 1e-9
# The pipelined exchange's small memory (pipe)
P_BALL_P, P_BALL_V = 0, 3  # the heavy balls of the position and velocity channels (3 each)
P_A0 = 6  # the leader's a0 of the last step (3)
P_STEPS = 9  # steps taken
PIPE_SIZE = 10
# The pipelined memory's and plans' first axis: the observer's position and velocity channels
CHANNELS = 2


@kernel
def outer_step_kernel(c, nbc, state, rows, t_s, p_m, v_mps, yaw_rad, plans, memory, pipe):
    """One outer step of one follower, compiled: observer (10)-(12), position law (19)-(21),
    limits, (34). Updates state in place and returns the output vector (OUT_SIZE, then the
    plan when the exchange is pipelined).

    nbc (n, NB_SIZE): per neighbour a_ij (the observer's; 0 for one not trusted now), d_ij = d_i0 - d_j0
    (3) and w_ij (the position law's: ``PositionGains.law_weights``, the gain rule); rows (n, ROW_SIZE): each
    neighbour's EstimateMessage.row (its t_s, then its flat values); t_s the step's time;
    p_m, v_mps (3,) the vehicle's; yaw_rad the frame of (34) (the vehicle's yaw).
    Pipelined exchange (c[C_PIPELINED]): plans (n, 2, M, 3) the neighbours' published plans (the
    leader's row unused); memory (CHANNELS, 3, M + 1, 3) per channel the plans of the last two steps
    and the last sources, pipe (PIPE_SIZE,): the heavy balls (2 x 3), the leader's last a0 (3), the
    steps taken; ``pipelined_rates``. Unused (any shape) with the Jacobi exchange.
    """
    n = rows.shape[0]
    weights = nbc[:, NB_A]  # views, not copies: an allocation costs as much as a neighbour's arithmetic
    offset_diffs = nbc[:, NB_OFFSET:NB_OFFSET + 3]
    nb_t = rows[:, 0]
    nb = rows[:, 1:]
    dt_s, g, mass, yaw_d = c[C_DT], c[C_G], c[C_MASS], c[C_YAW_D]
    eta, alpha = c[C_ETA:C_ETA + 3], c[C_ALPHA:C_ALPHA + 3]
    k1, k2, a1, a2 = c[C_K1], c[C_K2], c[C_A1], c[C_A2]
    drag = c[C_DRAG:C_DRAG + 3]
    a_max, a_z_min, tan_tilt, limited = c[C_A_MAX], c[C_AZ_MIN], c[C_TAN_TILT], c[C_LIMITED] != 0.0
    predict = c[C_PREDICT] != 0.0
    pipelined = c[C_PIPELINED] != 0.0
    pe, ve = state[S_P_EST:S_P_EST + 3], state[S_V_EST:S_V_EST + 3]
    if state[S_STARTED] != 0.0:
        _advance_estimates(state, t_s - state[S_T], dt_s, eta, alpha, pipelined, memory)
    state[S_T] = t_s
    state[S_STARTED] = 1.0
    # The neighbours' messages (of the last step), brought to t (EstimateMessage.predicted); one
    # buffer for the four (an allocation costs as much as a neighbour's arithmetic).
    nb_now = np.empty((4, n, 3))
    nb_pe, nb_ve, nb_p, nb_v = nb_now[0], nb_now[1], nb_now[2], nb_now[3]
    for j in range(n):
        dt = t_s - nb_t[j] if predict else 0.0
        h = 0.5 * dt * dt
        for a in range(3):
            if predict:
                nb_pe[j, a] = nb[j, M_P_EST + a] + dt * nb[j, M_P_EST_RATE + a]
                nb_ve[j, a] = nb[j, M_V_EST + a] + dt * nb[j, M_V_EST_RATE + a]
                nb_p[j, a] = nb[j, M_P + a] + dt * nb[j, M_V + a] + h * nb[j, M_A + a]
                nb_v[j, a] = nb[j, M_V + a] + dt * nb[j, M_A + a]
            else:
                nb_pe[j, a] = nb[j, M_P_EST + a]
                nb_ve[j, a] = nb[j, M_V_EST + a]
                nb_p[j, a] = nb[j, M_P + a]
                nb_v[j, a] = nb[j, M_V + a]
    total = 0.0
    for j in range(n):
        total += weights[j]
    m_plan = memory.shape[2] - 1 if pipelined else 0
    if total == 0.0:
        # No neighbour trusted (all out of the sums): hold where the vehicle is, with the
        # observer dead-reckoning the leader at its last velocity estimate, until one is back.
        if state[S_HOLDING] == 0.0:
            state[S_HOLDING] = 1.0
            for a in range(3):
                state[S_HOLD_P + a] = p_m[a]
        p_rate = (ve[0], ve[1], ve[2])
        v_rate = (0.0, 0.0, 0.0)
        # The law (19)-(21) with one neighbour standing still at the hold point: k1 sig(p_hold - p)
        # + k2 sig(-v) + (k/m) v + g e_z.
        hold = np.zeros((1, 3))
        for a in range(3):
            hold[0, a] = state[S_HOLD_P + a]
        zero3, zero13 = np.zeros(3), np.zeros((1, 3))
        plan_p = plan_v = np.zeros((m_plan + 1, 3))
        u = position_command_xyz(k1, k2, a1, a2, np.ones(1), zero3, zero3, zero3, p_m, v_mps, zero13, zero13,
                                 zero13, hold, zero13, drag, g)
    else:
        if state[S_HOLDING] != 0.0:  # neighbours are back: the pipelined memory starts afresh
            state[S_HOLDING] = 0.0
            memory[:] = 0.0
            pipe[:] = 0.0
        if pipelined:  # (10)-(12) with the pipelined exchange (agents/observer.py)
            p_rate, v_rate, plan_p, plan_v = _pipelined_observer(c, weights, pe, ve, nb_pe, nb_ve, nb, dt_s, eta, alpha,
                                                                 plans, memory, pipe)
        else:  # (10)-(12), their sums kept for a step that comes late (_advance_estimates)
            plan_p = plan_v = np.zeros((m_plan + 1, 3))
            sp = consensus_sums_xyz(pe, weights, nb_pe, nb[:, M_P_EST_RATE:M_P_EST_RATE + 3])
            sv = consensus_sums_xyz(ve, weights, nb_ve, nb[:, M_V_EST_RATE:M_V_EST_RATE + 3])
            for i in range(N_CONSENSUS_SUMS):
                state[S_P_SUMS + i] = sp[i]
                state[S_V_SUMS + i] = sv[i]
            # The decay of (14) is exact over one step when the neighbours' information is of the
            # last step (always so in lockstep on a clean network; within jitter in real time).
            # Against information two or more steps old (a delaying or lossy network) closing
            # Delta_i that fast limit-cycles, and the rates' cycle enters (19)-(21) through
            # vhat'; spread over DELAYED_DECAY_SPREAD times that age it does not
            # (docs/design/faults-network.md). Continuous time: (10)-(12) either way.
            age = dt_s
            for j in range(n):
                if weights[j] > 0.0 and t_s - nb_t[j] > age:
                    age = t_s - nb_t[j]
            horizon = DELAYED_DECAY_SPREAD * age if age >= 2.0 * dt_s * (1.0 - STALE_AGE_REL_TOL) else dt_s
            p_rate = rate_from_sums_xyz(sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6], eta, alpha, horizon)
            v_rate = rate_from_sums_xyz(sv[0], sv[1], sv[2], sv[3], sv[4], sv[5], sv[6], eta, alpha, horizon)
        law_weights = nbc[:, NB_LAW]
        u = position_command_xyz(k1, k2, a1, a2, law_weights, pe, ve, v_rate, p_m, v_mps, offset_diffs,
                                 nb_pe, nb_ve, nb_p, nb_v, drag, g)  # (19)-(21)
    ux, uy, uz, saturated = limit_command_xyz(u[0], u[1], u[2], a_max, a_z_min, tan_tilt, limited)
    thrust_n, theta_d, psi_d, phi_d = desired_thrust_attitude_xyz(ux, uy, uz, yaw_d, mass, yaw_rad)  # (34)
    accel = commanded_acceleration_xyz(ux, uy, uz, v_mps[0], v_mps[1], v_mps[2], drag[0], drag[1], drag[2], g)
    out = np.empty(OUT_SIZE + CHANNELS * 3 * m_plan)
    for m in range(m_plan):  # entries 1..M of each plan: what the neighbours read next step
        for a in range(3):
            out[OUT_SIZE + 3 * m + a] = plan_p[m + 1, a]
            out[OUT_SIZE + 3 * (m_plan + m) + a] = plan_v[m + 1, a]
    out[O_T] = t_s
    msg = out[O_MSG:O_MSG + FLAT_SIZE]
    for a in range(3):
        state[S_P_RATE + a] = p_rate[a]
        state[S_V_RATE + a] = v_rate[a]
        msg[M_P_EST + a] = pe[a]
        msg[M_P_EST_RATE + a] = p_rate[a]
        msg[M_V_EST + a] = ve[a]
        msg[M_V_EST_RATE + a] = v_rate[a]
        msg[M_P + a] = p_m[a]
        msg[M_V + a] = v_mps[a]
        msg[M_A + a] = accel[a]
        out[O_U + a] = u[a]
    out[O_THRUST] = thrust_n
    out[O_ATT_D], out[O_ATT_D + 1], out[O_ATT_D + 2] = theta_d, psi_d, phi_d
    out[O_SATURATED] = 1.0 if saturated else 0.0
    return out


@kernel
def _advance_estimates(state, tau, dt_s, eta, alpha, pipelined, memory):
    """Bring the estimates from the last step to now, tau later (explicit Euler of (10)-(12)).

    The last step's rate was made for an interval of dt_s: its decay of (14) is the exact one
    over dt_s. A step that comes late (real time: a stall) or early must not hold that rate over
    tau, or Delta_i overshoots by tau / dt_s; so the rate is made again for tau from the last
    step's sums (Jacobi), or the pipelined plan is followed over the steps tau spans. On time
    (tau = dt_s up to rounding: lockstep, the reference simulator) it is the stored rate."""
    late = dt_s > 0.0 and abs(tau - dt_s) > ON_TIME_REL_TOL * dt_s and state[S_HOLDING] == 0.0
    for ch in range(CHANNELS):
        est, rate, sums = (S_P_EST, S_P_RATE, S_P_SUMS) if ch == 0 else (S_V_EST, S_V_RATE, S_V_SUMS)
        if not late or (not pipelined and state[sums + SUMS_TOTAL] == 0.0):  # on time, or no step yet to remake
            for a in range(3):
                state[est + a] += tau * state[rate + a]
        elif not pipelined:
            s = state[sums:sums + N_CONSENSUS_SUMS]
            r = rate_from_sums_xyz(s[0], s[1], s[2], s[3], s[4], s[5], s[6], eta, alpha, tau)
            for a in range(3):
                state[est + a] += tau * r[a]
        else:  # the rate of the last step over its own dt, then the plan's entries for the rest
            plan = memory[ch, 0]
            m_max = plan.shape[0] - 1
            first = min(tau, dt_s)
            rest = tau - first
            for a in range(3):
                state[est + a] += first * state[rate + a]
            m = 1
            while rest > 0.0:
                span = min(rest, dt_s)
                for a in range(3):
                    state[est + a] += span * plan[min(m, m_max), a]
                rest -= span
                m += 1


@kernel
def _pipelined_observer(c, weights, pe, ve, nb_pe, nb_ve, nb, dt_s, eta, alpha, plans, memory, pipe):
    """The observer's rates with the pipelined exchange: Delta_i of (10) for both channels,
    the leader's sources, then ``pipelined_rates``. Returns (p_rate, v_rate, plan_p, plan_v),
    the plans (M+1, 3) this step's (the memory's, moved on)."""
    n = weights.shape[0]
    li = int(c[C_LEADER])
    d_i = 0.0
    dpx = dpy = dpz = dvx = dvy = dvz = 0.0  # Delta_i = sum_j a_ij (xhat_i - xhat_j), both channels
    for j in range(n):
        w = weights[j]
        d_i += w
        dpx += w * (pe[0] - nb_pe[j, 0])
        dpy += w * (pe[1] - nb_pe[j, 1])
        dpz += w * (pe[2] - nb_pe[j, 2])
        dvx += w * (ve[0] - nb_ve[j, 0])
        dvy += w * (ve[1] - nb_ve[j, 1])
        dvz += w * (ve[2] - nb_ve[j, 2])
    k = int(pipe[P_STEPS])
    if li < 0:  # every neighbour a follower: no leader's sources
        b_i = 0.0
        v0 = a0 = da0 = (0.0, 0.0, 0.0)
    else:  # the leader's v0 now (its message, brought to t), its a0, and a0's change
        b_i = weights[li]
        v0 = (nb_ve[li, 0], nb_ve[li, 1], nb_ve[li, 2])
        a0 = (nb[li, M_V_EST_RATE], nb[li, M_V_EST_RATE + 1], nb[li, M_V_EST_RATE + 2])
        if k > 0:
            da0 = ((a0[0] - pipe[P_A0]) / dt_s, (a0[1] - pipe[P_A0 + 1]) / dt_s, (a0[2] - pipe[P_A0 + 2]) / dt_s)
        else:
            da0 = (0.0, 0.0, 0.0)
        pipe[P_A0], pipe[P_A0 + 1], pipe[P_A0 + 2] = a0
    weights_hb = c[C_SIZE:]
    # The follower neighbours' weights and plans: the neighbours' as they stand, the leader's left out.
    p_rate = pipelined_rates((dpx, dpy, dpz), d_i, b_i, weights, plans[:, 0], li, v0, a0, eta, alpha, dt_s, k,
                             weights_hb, memory[0, 0], memory[0, 1], memory[0, 2], pipe[P_BALL_P:P_BALL_P + 3])
    v_rate = pipelined_rates((dvx, dvy, dvz), d_i, b_i, weights, plans[:, 1], li, a0, da0, eta, alpha, dt_s, k,
                             weights_hb, memory[1, 0], memory[1, 1], memory[1, 2], pipe[P_BALL_V:P_BALL_V + 3])
    pipe[P_STEPS] = k + 1
    return p_rate, v_rate, memory[0, 0], memory[1, 0]
